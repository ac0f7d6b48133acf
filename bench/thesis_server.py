"""The thesis's relay design, as the baseline of bench/relay_fanout.rs (labelled "thesis").

Like the 2022 thesis's server: every connection is added to one set, and every message received
from anyone is broadcast to the whole set (the sender included) with `websockets.broadcast`. No
channels, no checks. Only the benchmark's needs were added: a --port flag, a raised open-file
limit (to hold 1000 subscribers) and a clean exit on SIGTERM.
"""

import argparse
import asyncio
import resource
import signal

import websockets
from websockets.asyncio.server import broadcast, serve

CONNECTIONS = set()


async def handler(websocket):
    CONNECTIONS.add(websocket)
    try:
        async for message in websocket:
            broadcast(CONNECTIONS, message)
    except websockets.ConnectionClosed:
        pass
    finally:
        CONNECTIONS.remove(websocket)


async def main(host, port):
    stop = asyncio.get_running_loop().create_future()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set_result, None)
    async with serve(handler, host, port):
        await stop


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=5678)
    args = parser.parse_args()
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    asyncio.run(main(args.host, args.port))
