//! Property tests: real wire frames, mutated as an attacker or a broken network would (bit flips,
//! truncation, huge counts and numbers, repeated and reordered fields), against the parsers.
//!
//! Whatever the input: no panic; a failure is one clear line with a listed reason and a close
//! code; and whatever passes is safe to forward byte for byte (it parses the same again, obeys
//! every limit, and means the same to any JSON parser, because no key repeats).
//!
//! The frames are the tracker's own output on real faces (`tests/data/frames.jsonl`, see the
//! README there). `PROPTEST_CASES` overrides the number of cases (CI keeps the default).

use std::collections::BTreeMap;

use kamen_protocol::{
    FaceFrame, MAX_DEPTH, MAX_ENTRIES, MAX_MESSAGE_BYTES, MAX_NAME_LEN, ProtocolError, parse_frame,
    parse_incoming, parse_thesis,
};
use proptest::prelude::*;
use proptest::sample::{Index, select};
use serde_json::Value;

/// Cases per property unless `PROPTEST_CASES` says otherwise: about a second each in release.
const CASES: u32 = 2000;

fn config() -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(CASES);
    ProptestConfig {
        cases,
        ..ProptestConfig::default()
    }
}

/// The tracker's frames, one per line, exactly as it sent them.
fn real_frames() -> Vec<String> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/frames.jsonl");
    let text = std::fs::read_to_string(path).expect("tests/data/frames.jsonl");
    let frames: Vec<String> = text.lines().map(str::to_owned).collect();
    assert!(
        frames.len() >= 10,
        "the fixture has {} frames",
        frames.len()
    );
    for frame in &frames {
        parse_frame(frame).unwrap_or_else(|e| panic!("a fixture frame is invalid: {e}"));
    }
    frames
}

fn frame() -> impl Strategy<Value = String> {
    select(real_frames())
}

/// What every failure must look like: one line, a listed reason, a websocket close code.
fn assert_clear(err: &ProtocolError) {
    let text = err.to_string();
    assert!(!text.is_empty() && !text.contains('\n'), "{text:?}");
    assert!(ProtocolError::REASONS.contains(&err.reason()), "{text}");
    assert!(matches!(err.close_code(), 1007 | 1008), "{text}");
    if let ProtocolError::Invalid(e) | ProtocolError::TooComplex(e) = err {
        assert!(!e.field.is_empty() && !e.problem.is_empty(), "{text}");
    }
}

/// Checks the parsers on `text`: clear errors, and what passes is safe to forward.
fn check(text: &str) -> Result<(), TestCaseError> {
    match parse_frame(text) {
        Err(err) => assert_clear(&err),
        Ok(frame) => {
            prop_assert!(text.len() <= MAX_MESSAGE_BYTES);
            prop_assert!(frame.validate().is_ok());
            // Any JSON parser reads the same: re-encoding the generic value (which keeps one
            // value per key) yields the same frame, and it has no top-level `type`.
            let value: Value = serde_json::from_str(text).unwrap();
            prop_assert!(value.get("type").is_none());
            prop_assert!(within_limits(&value, 1), "{text}");
            let again = parse_frame(&value.to_string()).expect("re-encoded frame parses");
            prop_assert_eq!(&again, &frame);
            prop_assert_eq!(parse_frame(&frame.to_json()).unwrap(), frame);
        }
    }
    for result in [parse_incoming(text).map(drop), parse_thesis(text).map(drop)] {
        if let Err(err) = result {
            assert_clear(&err);
        }
    }
    Ok(())
}

/// Depth, entry counts, string sizes and numbers of a generic JSON value, checked independently
/// of the crate's own walker.
fn within_limits(value: &Value, depth: usize) -> bool {
    let text_ok = |s: &str| s.len() <= MAX_NAME_LEN && !s.chars().any(char::is_control);
    match value {
        Value::Null | Value::Bool(_) => true,
        Value::Number(n) => n.as_f64().is_some_and(|x| x.abs() <= f64::from(f32::MAX)),
        Value::String(s) => text_ok(s),
        Value::Array(items) => {
            depth <= MAX_DEPTH
                && items.len() <= MAX_ENTRIES
                && items.iter().all(|v| within_limits(v, depth + 1))
        }
        Value::Object(map) => {
            depth <= MAX_DEPTH
                && map.len() <= MAX_ENTRIES
                && map
                    .iter()
                    .all(|(k, v)| text_ok(k) && within_limits(v, depth + 1))
        }
    }
}

/// Writes `value` with the entries of every object in the order `order` picks (a stable shuffle).
fn write_reordered(value: &Value, order: &mut impl FnMut(usize) -> usize, out: &mut String) {
    match value {
        Value::Object(map) => {
            let mut entries: Vec<_> = map.iter().collect();
            for i in (1..entries.len()).rev() {
                entries.swap(i, order(i + 1));
            }
            out.push('{');
            for (n, (key, item)) in entries.into_iter().enumerate() {
                if n > 0 {
                    out.push(',');
                }
                out.push_str(&Value::String(key.clone()).to_string());
                out.push(':');
                write_reordered(item, order, out);
            }
            out.push('}');
        }
        Value::Array(items) => {
            out.push('[');
            for (n, item) in items.iter().enumerate() {
                if n > 0 {
                    out.push(',');
                }
                write_reordered(item, order, out);
            }
            out.push(']');
        }
        other => out.push_str(&other.to_string()),
    }
}

/// Positions of the numbers in a frame's text (start, end).
fn number_spans(text: &str) -> Vec<(usize, usize)> {
    let bytes = text.as_bytes();
    let mut spans = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let starts = bytes[i].is_ascii_digit() || bytes[i] == b'-';
        if starts && i > 0 && matches!(bytes[i - 1], b':' | b',' | b'[') {
            let end = i
                + 1
                + bytes[i + 1..]
                    .iter()
                    .take_while(|b| {
                        b.is_ascii_digit() || matches!(b, b'.' | b'e' | b'E' | b'-' | b'+')
                    })
                    .count();
            spans.push((i, end));
            i = end;
        } else {
            i += 1;
        }
    }
    spans
}

/// Numbers no tracker sends: huge, beyond f32, beyond f64, beyond u64, negative zero, exotic.
fn extreme_number() -> impl Strategy<Value = String> {
    prop_oneof![
        select(vec![
            "1e39",
            "-1e39",
            "3.5e38",
            "1e308",
            "1e309",
            "-1e400",
            "18446744073709551616",
            "99999999999999999999999999999",
            "-9223372036854775809",
            "-0",
            "0e0",
            "1E+2",
            "0.0000000000000000000000000000000000000000000001",
            "-0.0",
        ])
        .prop_map(str::to_owned),
        any::<f64>().prop_map(|x| format!("{x:e}")),
        any::<i128>().prop_map(|x| x.to_string()),
    ]
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn bit_flips(frame in frame(), flips in prop::collection::vec((any::<Index>(), 0..8u8), 1..8)) {
        let mut bytes = frame.into_bytes();
        for (at, bit) in flips {
            let i = at.index(bytes.len());
            bytes[i] ^= 1 << bit;
        }
        // The relay only ever sees text messages (the websocket layer checks UTF-8).
        check(&String::from_utf8_lossy(&bytes))?;
    }

    #[test]
    fn truncation(frame in frame(), at in any::<Index>()) {
        let mut end = at.index(frame.len());
        while !frame.is_char_boundary(end) {
            end -= 1;
        }
        let cut = &frame[..end];
        check(cut)?;
        prop_assert!(parse_frame(cut).is_err(), "a cut frame is never complete: {}", cut);
    }

    #[test]
    fn extreme_numbers(frame in frame(), at in any::<Index>(), number in extreme_number()) {
        let spans = number_spans(&frame);
        let (start, end) = spans[at.index(spans.len())];
        check(&format!("{}{number}{}", &frame[..start], &frame[end..]))?;
        // The same number in a field no version knows is held to the same rule.
        check(&format!("{{\"extra\":[{number}],{}", &frame[1..]))?;
    }

    #[test]
    fn huge_counts(
        frame in frame(),
        entries in 0..3 * MAX_ENTRIES,
        depth in 0..4 * MAX_DEPTH,
        string in 0..4 * MAX_NAME_LEN,
        group in select(vec!["shapes", "extra", "head", "legacy"]),
    ) {
        let mut value: Value = serde_json::from_str(&frame).unwrap();
        // Many entries in one object, nesting, a long string: each on its own and all at once.
        let many: serde_json::Map<String, Value> =
            (0..entries).map(|i| (format!("k{i}"), Value::from(0.5))).collect();
        let mut nested = Value::from("x".repeat(string));
        for _ in 0..depth {
            nested = Value::Array(vec![nested]);
        }
        for (key, item) in [(group, Value::Object(many)), ("nested", nested)] {
            let mut one = value.clone();
            one[key] = item.clone();
            check(&one.to_string())?;
            value[key] = item;
        }
        check(&value.to_string())?;
    }

    #[test]
    fn repeated_fields(frame in frame(), at in any::<Index>(), with_other in any::<bool>()) {
        // A key written twice, with the same value or another one, is refused wherever it is.
        let keys: Vec<usize> = frame.match_indices("\":").map(|(i, _)| i).collect();
        let end = keys[at.index(keys.len())] + 1;
        let start = frame[..end - 1].rfind('"').unwrap();
        let key = &frame[start..end];
        let value_end = end + 1 + frame[end + 1..]
            .find([',', '}'])
            .unwrap();
        let value = &frame[end + 1..value_end];
        let repeated = if with_other && !value.starts_with(['{', '[']) { "0" } else { value };
        let text = format!("{}{key}:{repeated},{}", &frame[..start], &frame[start..]);
        check(&text)?;
        if !value.starts_with(['{', '[']) {
            prop_assert!(
                matches!(parse_frame(&text), Err(ProtocolError::DuplicateKey(_))),
                "{}", text
            );
        }
    }

    #[test]
    fn reordered_fields(frame in frame(), seed in any::<u64>()) {
        let value: Value = serde_json::from_str(&frame).unwrap();
        let mut state = seed | 1;
        let mut order = |n: usize| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % n as u64) as usize
        };
        let mut text = String::new();
        write_reordered(&value, &mut order, &mut text);
        check(&text)?;
        // Field order means nothing: the same frame either way.
        prop_assert_eq!(parse_frame(&text).unwrap(), parse_frame(&frame).unwrap());
    }

    #[test]
    fn arbitrary_text_never_panics(text in ".{0,300}") {
        check(&text)?;
    }
}

#[test]
fn the_fixture_is_the_trackers_full_output() {
    // Faces with every group, the ARKit shapes and the thesis's values, in capture order.
    let frames: Vec<FaceFrame> = real_frames()
        .iter()
        .map(|f| parse_frame(f).unwrap())
        .collect();
    let in_order = |w: &[FaceFrame]| w[0].source != w[1].source || w[0].seq < w[1].seq;
    assert!(frames.windows(2).all(in_order));
    assert_eq!(
        frames
            .iter()
            .filter(|f| f.source != frames[0].source)
            .count(),
        13
    );
    let full = frames
        .iter()
        .filter(|f| f.face && f.head.is_some() && f.legacy.is_some());
    let shapes: BTreeMap<usize, usize> = full.fold(BTreeMap::new(), |mut counts, f| {
        *counts.entry(f.shapes.len()).or_default() += 1;
        counts
    });
    assert!(shapes.keys().any(|&n| n >= 20), "{shapes:?}");
}
