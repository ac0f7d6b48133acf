//! Round-trip and rejection tests on hand-written JSON.

use kamen_protocol::{
    ARKIT_BLENDSHAPES, Control, FaceFrame, Incoming, MAX_DEPTH, MAX_ENTRIES, MAX_MESSAGE_BYTES,
    MAX_NAME_LEN, ProtocolError, RecordedFrame, parse_frame, parse_incoming, parse_thesis,
    valid_channel_name,
};

const FULL: &str = r#"{
  "v": 1, "seq": 42, "t_us": 1765432100000000, "source": "webcam-1", "face": true,
  "head":  { "yaw": 0.1, "pitch": -0.2, "roll": 0.05, "x": 0.01, "y": -0.02, "z": 0.0 },
  "eyes":  { "blink_l": 0.9, "blink_r": 0.1, "gaze_l": [0.2, -0.1], "gaze_r": [0.25, -0.1] },
  "mouth": { "open": 0.5, "wide": 0.3, "smile_l": 0.0, "smile_r": 0.1,
             "visemes": { "a": 0.6, "i": 0.0, "u": 0.0, "e": 0.0, "o": 0.2 } },
  "brows": { "up_l": -0.5, "up_r": 0.5 },
  "shapes": { "jawOpen": 0.5, "eyeBlinkLeft": 0.9 },
  "legacy": { "gap": 0.03, "rot": 0.01, "nod": 3.5, "turn": -10.0, "blinkL": 0.05,
              "blinkR": 0.3, "eye_L_H": 0.5, "eye_R_H": 0.5, "eye_L_V": 0.4, "eye_R_V": 0.6 }
}"#;

fn with(path: &[&str], value: serde_json::Value) -> String {
    let mut json: serde_json::Value = serde_json::from_str(FULL).unwrap();
    let mut node = &mut json;
    for key in &path[..path.len() - 1] {
        node = &mut node[*key];
    }
    node[path[path.len() - 1]] = value;
    json.to_string()
}

fn rejected_field(text: &str) -> String {
    match parse_frame(text) {
        Err(ProtocolError::Invalid(e)) => e.field,
        other => panic!("expected a validation error, got {other:?}"),
    }
}

#[test]
fn full_frame_round_trips() {
    let frame = parse_frame(FULL).unwrap();
    assert_eq!(frame.seq, 42);
    assert_eq!(frame.eyes.unwrap().gaze_l, [0.2, -0.1]);
    assert_eq!(frame.mouth.unwrap().visemes.o, 0.2);
    assert_eq!(frame.shapes["jawOpen"], 0.5);
    assert_eq!(frame.legacy.unwrap().blink_r, 0.3);
    let again = parse_frame(&frame.to_json()).unwrap();
    assert_eq!(frame, again);
    // The thesis's field names survive serialization exactly.
    let json: serde_json::Value = serde_json::from_str(&frame.to_json()).unwrap();
    for key in [
        "gap", "rot", "nod", "turn", "blinkL", "blinkR", "eye_L_H", "eye_R_H", "eye_L_V", "eye_R_V",
    ] {
        assert!(json["legacy"].get(key).is_some(), "legacy.{key} missing");
    }
}

#[test]
fn optional_groups_may_be_absent_and_unknown_fields_are_ignored() {
    let text =
        r#"{"v":1,"seq":0,"t_us":5,"source":"s","face":false,"extra":{"x":1},"future":[1,2]}"#;
    let frame = parse_frame(text).unwrap();
    assert!(!frame.face);
    assert!(frame.head.is_none() && frame.eyes.is_none() && frame.legacy.is_none());
    assert!(frame.shapes.is_empty());
    // Absent groups are not serialized either.
    assert!(!frame.to_json().contains("head"));
    let partial = r#"{"v":1,"seq":0,"t_us":5,"source":"s","face":true,"mouth":{"open":0.4}}"#;
    let mouth = parse_frame(partial).unwrap().mouth.unwrap();
    assert_eq!((mouth.open, mouth.wide, mouth.visemes.a), (0.4, 0.0, 0.0));
}

#[test]
fn out_of_range_values_name_their_field() {
    assert_eq!(
        rejected_field(&with(&["eyes", "blink_l"], 1.5.into())),
        "eyes.blink_l"
    );
    assert_eq!(
        rejected_field(&with(&["eyes", "gaze_r"], serde_json::json!([0.0, -1.2]))),
        "eyes.gaze_r[1]"
    );
    assert_eq!(
        rejected_field(&with(&["head", "yaw"], 4.0.into())),
        "head.yaw"
    );
    assert_eq!(
        rejected_field(&with(&["mouth", "visemes", "u"], (-0.1).into())),
        "mouth.visemes.u"
    );
    assert_eq!(
        rejected_field(&with(&["brows", "up_r"], 2.0.into())),
        "brows.up_r"
    );
    assert_eq!(
        rejected_field(&with(&["shapes", "jawOpen"], 1.01.into())),
        "shapes.jawOpen"
    );
    assert_eq!(
        rejected_field(&with(&["legacy", "blinkL"], (-1.0).into())),
        "legacy.blinkL"
    );
    let err = parse_frame(&with(&["eyes", "blink_r"], 7.0.into())).unwrap_err();
    assert_eq!(err.to_string(), "`eyes.blink_r`: 7 is outside 0..1");
    assert_eq!(err.close_code(), 1007);
    assert_eq!(err.reason(), "range");
}

#[test]
fn non_finite_numbers_are_rejected() {
    // JSON has no NaN literal: it is a syntax error.
    let nan = FULL.replace("\"yaw\": 0.1", "\"yaw\": NaN");
    assert!(matches!(parse_frame(&nan), Err(ProtocolError::Json(_))));
    // A number too large for f32 becomes infinite and is caught by validation.
    let err = parse_frame(&with(&["head", "x"], serde_json::json!(1e300))).unwrap_err();
    assert!(
        matches!(&err, ProtocolError::Invalid(e) if e.field == "head.x"),
        "{err}"
    );
    assert!(err.to_string().contains("not a finite number"));
}

#[test]
fn wrong_schema_and_version_are_rejected() {
    let err = parse_frame(&with(&["v"], 2.into())).unwrap_err();
    assert_eq!((err.reason(), err.close_code()), ("version", 1008));
    assert!(err.to_string().contains("unsupported version 2"));
    let err = parse_frame(&with(&["seq"], "forty-two".into())).unwrap_err();
    assert_eq!((err.reason(), err.close_code()), ("schema", 1007));
    let err = parse_frame(r#"{"v":1,"t_us":5,"source":"s","face":true}"#).unwrap_err();
    assert!(err.to_string().contains("missing field `seq`"), "{err}");
    let err = parse_frame("{\"v\":1,").unwrap_err();
    assert_eq!(err.reason(), "json");
    assert!(matches!(
        parse_frame("[1,2,3]"),
        Err(ProtocolError::Schema(_))
    ));
}

#[test]
fn oversized_strings_and_messages_are_rejected() {
    assert_eq!(
        rejected_field(&with(&["source"], "x".repeat(65).into())),
        "source"
    );
    assert_eq!(
        rejected_field(&with(&["source"], "a\u{7}b".into())),
        "source"
    );
    let long_name = format!(r#"{{"{}": 0.5}}"#, "n".repeat(100));
    let text = with(&["shapes"], serde_json::from_str(&long_name).unwrap());
    assert!(rejected_field(&text).starts_with("shapes."));
    let many: serde_json::Map<_, _> = (0..129).map(|i| (format!("s{i}"), 0.5.into())).collect();
    let err = parse_frame(&with(&["shapes"], many.into())).unwrap_err();
    assert!(
        matches!(&err, ProtocolError::TooComplex(e) if e.field == "shapes"),
        "{err}"
    );
    assert_eq!((err.reason(), err.close_code()), ("structure", 1007));
    let huge = with(&["padding"], "p".repeat(MAX_MESSAGE_BYTES).into());
    let err = parse_frame(&huge).unwrap_err();
    assert!(matches!(err, ProtocolError::TooLarge(n) if n > MAX_MESSAGE_BYTES));
    assert_eq!((err.reason(), err.close_code()), ("too_large", 1008));
}

#[test]
fn thesis_messages_parse_flat() {
    let thesis = r#"{"gap": 0.02, "rot": -0.01, "nod": 5.0, "turn": 12.5, "blinkR": 0.31,
        "blinkL": 0.12, "eye_L_H": 0.48, "eye_R_H": 0.52, "eye_L_V": 0.5, "eye_R_V": 0.45}"#;
    let legacy = parse_thesis(thesis).unwrap();
    assert_eq!((legacy.turn, legacy.blink_l), (12.5, 0.12));
    assert!(legacy.blink_l < kamen_protocol::Legacy::BLINK_THRESHOLD);
    assert_eq!(parse_incoming(thesis).unwrap(), Incoming::Thesis(legacy));
    // A thesis message must carry all ten values.
    assert!(parse_thesis(r#"{"gap": 0.02}"#).is_err());
}

#[test]
fn incoming_distinguishes_frames_control_and_thesis() {
    assert!(matches!(parse_incoming(FULL).unwrap(), Incoming::Frame(f) if f.seq == 42));
    let gone = Control::PublisherGone {
        channel: "default".into(),
    };
    assert_eq!(
        gone.to_json(),
        r#"{"type":"publisher_gone","channel":"default"}"#
    );
    assert_eq!(
        parse_incoming(&gone.to_json()).unwrap(),
        Incoming::Control(gone)
    );
    let welcome = r#"{"type":"welcome","channel":"c","publisher":true}"#;
    assert_eq!(
        parse_incoming(welcome).unwrap(),
        Incoming::Control(Control::Welcome {
            channel: "c".into(),
            publisher: true
        })
    );
    assert!(parse_incoming(r#"{"type":"nonsense"}"#).is_err());
    // An invalid frame is not silently taken for something else.
    assert!(parse_incoming(&with(&["eyes", "blink_l"], 3.into())).is_err());
}

#[test]
fn recorded_frames_round_trip() {
    let params = parse_frame(FULL).unwrap();
    let line = RecordedFrame {
        frame: 7,
        t_us: params.t_us,
        face: true,
        landmarks: Some(vec![[1.5, 2.5, -0.5]; 478]),
        blendshapes: Some(kamen_protocol::Blendshapes(std::array::from_fn(|i| {
            i as f32 / 64.0
        }))),
        params: params.clone(),
        clock: None,
    };
    let text = serde_json::to_string(&line).unwrap();
    // The scores by ARKit name, in ARKit's order.
    assert!(
        text.contains(r#""blendshapes":{"eyeBlinkLeft":0.0,"eyeLookDownLeft":0.015625,"#),
        "{text}"
    );
    assert!(text.contains(r#""tongueOut":0.796875}"#), "{text}");
    assert!(
        !text.contains("clock"),
        "a usable clock is not mentioned: {text}"
    );
    let back: RecordedFrame = serde_json::from_str(&text).unwrap();
    assert_eq!(back, line);
    let stalled = RecordedFrame {
        clock: Some(kamen_protocol::ClockNote::FrameRate),
        ..line.clone()
    };
    let text = serde_json::to_string(&stalled).unwrap();
    assert!(text.contains(r#""clock":"frame_rate""#), "{text}");
    assert_eq!(
        serde_json::from_str::<RecordedFrame>(&text).unwrap(),
        stalled
    );
    let none = RecordedFrame {
        landmarks: None,
        face: false,
        params: FaceFrame::new(0, 1, "t"),
        ..line
    };
    let text = serde_json::to_string(&none).unwrap();
    assert!(text.contains("\"landmarks\":null"));
}

#[test]
fn channel_names_are_url_safe_and_bounded() {
    assert!(valid_channel_name("default"));
    assert!(valid_channel_name("cam-2.left_eye"));
    assert!(valid_channel_name(&"a".repeat(MAX_NAME_LEN)));
    for bad in [
        "",
        "a b",
        "../x",
        "é",
        "a/b",
        "a?b",
        &"a".repeat(MAX_NAME_LEN + 1),
    ] {
        assert!(!valid_channel_name(bad), "{bad:?}");
    }
}

#[test]
fn a_frame_with_every_arkit_blendshape_is_valid() {
    let mut names = ARKIT_BLENDSHAPES.to_vec();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), 52, "distinct names");
    let mut frame = parse_frame(FULL).unwrap();
    frame.shapes = ARKIT_BLENDSHAPES
        .iter()
        .map(|n| (n.to_string(), 0.5))
        .collect();
    let text = frame.to_json();
    assert_eq!(parse_frame(&text).unwrap().shapes.len(), 52);
}

#[test]
fn duplicate_keys_are_rejected_at_any_depth() {
    let compact = with(&["v"], 1.into());
    for (text, field) in [
        // The issue's case: a first-value parser would read 5.
        (
            compact.replace("\"jawOpen\":0.5", "\"jawOpen\":5,\"jawOpen\":0.5"),
            "shapes.jawOpen",
        ),
        (
            compact.replace("\"seq\":42", "\"seq\":42,\"seq\":43"),
            "seq",
        ),
        (
            compact.replace("\"yaw\":0.1", "\"yaw\":0.1,\"yaw\":0.1"),
            "head.yaw",
        ),
        (
            compact.replacen('{', "{\"extra\":[{\"k\":1,\"k\":2}],", 1),
            "extra[0].k",
        ),
        // The same key spelled with an escape is the same key.
        (
            compact.replace("\"source\"", "\"sou\\u0072ce\":\"x\",\"source\""),
            "source",
        ),
    ] {
        match parse_frame(&text) {
            Err(ProtocolError::DuplicateKey(f)) => assert_eq!(f, field, "{text}"),
            other => panic!("{text}: {other:?}"),
        }
    }
    let err =
        parse_frame(&compact.replace("\"face\":true", "\"face\":true,\"face\":false")).unwrap_err();
    assert_eq!(err.to_string(), "duplicate key `face`");
    assert_eq!((err.reason(), err.close_code()), ("duplicate_key", 1007));
    // Thesis messages follow the same rule.
    assert!(matches!(
        parse_thesis(r#"{"gap":0.1,"gap":0.2}"#),
        Err(ProtocolError::DuplicateKey(_))
    ));
}

#[test]
fn unknown_fields_are_bounded_like_known_ones() {
    // Accepted within the limits, wherever they are.
    let fine = with(
        &["extra"],
        serde_json::json!({"note": "x".repeat(64), "n": [1, -2.5, null, true], "deep": {"a": {"b": 1}}}),
    );
    parse_frame(&fine).unwrap();
    for (value, field, says) in [
        (serde_json::json!("x".repeat(5000)), "extra", "5000 bytes"),
        (
            serde_json::json!({"note": "a\u{1}b"}),
            "extra.note",
            "control characters",
        ),
        (
            serde_json::json!([0, 1e300]),
            "extra[1]",
            "not a finite number",
        ),
        (
            serde_json::json!({"k\u{7f}": 1}),
            "extra.k\\u{7f}…",
            "control characters",
        ),
        (
            serde_json::json!({"k".repeat(65): 1}),
            "extra.kkkkkkkkkkkkkkkk…",
            "65 bytes",
        ),
    ] {
        let err = parse_frame(&with(&["extra"], value)).unwrap_err();
        match &err {
            ProtocolError::Invalid(e) => {
                assert_eq!(e.field, field);
                assert!(e.problem.contains(says), "{err}");
            }
            other => panic!("{field}: {other:?}"),
        }
        assert_eq!(err.reason(), "range");
    }
    // Depth and entry counts are bounded.
    let mut deep = serde_json::json!(1);
    for _ in 0..MAX_DEPTH {
        deep = serde_json::json!([deep]);
    }
    let err = parse_frame(&with(&["extra"], deep)).unwrap_err();
    assert!(matches!(&err, ProtocolError::TooComplex(_)), "{err}");
    assert!(
        err.to_string().contains("nested deeper than 8 levels"),
        "{err}"
    );
    let long = serde_json::json!(vec![0; MAX_ENTRIES + 1]);
    let err = parse_frame(&with(&["extra"], long)).unwrap_err();
    assert!(
        matches!(&err, ProtocolError::TooComplex(e) if e.field == "extra"),
        "{err}"
    );
    parse_frame(&with(&["extra"], serde_json::json!(vec![0; MAX_ENTRIES]))).unwrap();
}

#[test]
fn a_frame_must_not_carry_a_top_level_type() {
    let err = parse_frame(&with(&["type"], "publisher_gone".into())).unwrap_err();
    assert!(matches!(err, ProtocolError::ReservedType), "{err}");
    assert_eq!((err.reason(), err.close_code()), ("reserved_type", 1008));
    // Even `null`, and also as seen by a subscriber.
    assert!(parse_frame(&with(&["type"], serde_json::Value::Null)).is_err());
    assert!(matches!(
        parse_incoming(&with(&["type"], "welcome".into())),
        Err(ProtocolError::ReservedType)
    ));
    // Deeper down `type` is an ordinary unknown field.
    parse_frame(&with(&["extra"], serde_json::json!({"type": "x"}))).unwrap();
}

#[test]
fn every_reason_is_listed() {
    let errors = [
        parse_frame(&"x".repeat(MAX_MESSAGE_BYTES + 1)),
        parse_frame("{"),
        parse_frame("[]"),
        parse_frame(r#"{"a":1,"a":1}"#),
        parse_frame(&with(&["type"], 1.into())),
        parse_frame(&with(
            &["extra"],
            serde_json::json!(vec![0; MAX_ENTRIES + 1]),
        )),
        parse_frame(&with(&["v"], 3.into())),
        parse_frame(&with(&["eyes", "blink_l"], 3.into())),
    ];
    let reasons: Vec<&str> = errors
        .iter()
        .map(|e| e.as_ref().unwrap_err().reason())
        .collect();
    assert_eq!(reasons, ProtocolError::REASONS);
}
