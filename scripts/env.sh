# Shared settings of kamen's scripts; sourced, not run. Every value can be overridden from the
# environment.
KAMEN_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export KAMEN_ROOT
# Project-local downloads (onnxruntime, venvs, photos): never committed.
export KAMEN_DEPS=${KAMEN_DEPS:-$KAMEN_ROOT/.deps}
export KAMEN_ORT_VERSION=1.31.1
# The `ort` crate loads onnxruntime from here at run time (feature `load-dynamic`).
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$KAMEN_DEPS/onnxruntime/libonnxruntime.so.$KAMEN_ORT_VERSION}
# kamen-mesh runs its models through ONNX Runtime's OpenVINO provider, from the PyPI
# onnxruntime-openvino build (its own libonnxruntime beside the OpenVINO libraries).
export KAMEN_ORT_OPENVINO_VERSION=1.24.1
export KAMEN_ORT_OPENVINO_DYLIB=${KAMEN_ORT_OPENVINO_DYLIB:-$KAMEN_DEPS/onnxruntime-openvino/libonnxruntime.so.$KAMEN_ORT_OPENVINO_VERSION}
# Real faces and avatars for tests and benchmarks; read in place, never copied.
export KAMEN_MEDIA_DIR=${KAMEN_MEDIA_DIR:-$KAMEN_ROOT/../shared/media}
export KAMEN_PHOTOS_DIR=${KAMEN_PHOTOS_DIR:-$KAMEN_DEPS/photos}
# MediaPipe's Face Landmarker bundle (models/convert.sh converts it; the MediaPipe reference runs it).
export KAMEN_FACE_LANDMARKER_TASK=${KAMEN_FACE_LANDMARKER_TASK:-$KAMEN_DEPS/face_landmarker/face_landmarker.task}
export KAMEN_FACE_LANDMARKER_TASK_SHA256=64184e229b263107bc2b804c6625db1341ff2bb731874b0bcc2fe6544e0bc9ff
export KAMEN_MEDIAPIPE_PYTHON=${KAMEN_MEDIAPIPE_PYTHON:-$KAMEN_DEPS/venv-mediapipe/bin/python}
export PATH="$HOME/.cargo/bin:$PATH"
