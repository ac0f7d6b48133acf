//! Where every tracked (or replayed) frame goes: the JSONL file, the VMC receiver and the relay.

use kamen_protocol::RecordedFrame;

use crate::cli::Format;
use crate::error::TrackerError;
use crate::log;
use crate::publish::{PublishReport, Publisher, RelayStatus};
use crate::record::JsonlWriter;
use crate::vmc::VmcSender;

pub struct Outputs {
    pub jsonl: Option<JsonlWriter>,
    pub vmc: Option<VmcSender>,
    pub publisher: Option<Publisher>,
    pub format: Format,
    warned_invalid: bool,
}

impl Outputs {
    pub fn new(
        jsonl: Option<JsonlWriter>,
        vmc: Option<VmcSender>,
        publisher: Option<Publisher>,
        format: Format,
    ) -> Self {
        Outputs {
            jsonl,
            vmc,
            publisher,
            format,
            warned_invalid: false,
        }
    }

    pub fn relay_status(&self) -> RelayStatus {
        self.publisher
            .as_ref()
            .map_or_else(RelayStatus::off, Publisher::status)
    }

    pub fn emit(&mut self, record: &RecordedFrame) -> Result<(), TrackerError> {
        if let Some(jsonl) = &mut self.jsonl {
            jsonl.write(record)?;
        }
        if let Some(vmc) = &mut self.vmc {
            vmc.send(&record.params);
        }
        if let Some(publisher) = &self.publisher {
            match wire_message(record, self.format) {
                Ok(Some(text)) => publisher.offer(text),
                Ok(None) => {}
                Err(problem) => {
                    // A relay would reject (and count) it; keep the connection healthy instead.
                    if !self.warned_invalid {
                        log::warn(&format!(
                            "frame {} not published: {problem} (reported once)",
                            record.params.seq
                        ));
                        self.warned_invalid = true;
                    }
                }
            }
        }
        Ok(())
    }

    /// Flushes the file and closes the relay connection properly.
    pub fn finish(self) -> Result<Option<PublishReport>, TrackerError> {
        let jsonl = self.jsonl.map(JsonlWriter::finish).transpose();
        let report = self.publisher.map(Publisher::finish).transpose();
        jsonl?;
        report
    }
}

/// The text published for a frame: the kamen face frame, or the thesis's flat ten values
/// (nothing without a face, as the thesis's tracker sent nothing then).
pub fn wire_message(record: &RecordedFrame, format: Format) -> Result<Option<String>, String> {
    record.params.validate().map_err(|e| e.to_string())?;
    Ok(match format {
        Format::Kamen => Some(record.params.to_json()),
        Format::Thesis => record
            .params
            .legacy
            .filter(|_| record.params.face)
            .map(|legacy| serde_json::to_string(&legacy).expect("legacy values serialize")),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use kamen_protocol::{FaceFrame, Legacy};

    fn record(face: bool) -> RecordedFrame {
        let mut params = FaceFrame::new(3, 99, "t");
        params.face = face;
        params.legacy = Some(Legacy {
            gap: 0.02,
            blink_l: 0.3,
            ..Legacy::default()
        });
        RecordedFrame {
            frame: 3,
            t_us: 99,
            face,
            landmarks: None,
            blendshapes: None,
            params,
            clock: None,
        }
    }

    #[test]
    fn thesis_messages_are_exactly_the_ten_values() {
        let text = wire_message(&record(true), Format::Thesis)
            .unwrap()
            .unwrap();
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        let mut keys: Vec<_> = value.as_object().unwrap().keys().cloned().collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "blinkL", "blinkR", "eye_L_H", "eye_L_V", "eye_R_H", "eye_R_V", "gap", "nod",
                "rot", "turn"
            ]
        );
        assert_eq!(wire_message(&record(false), Format::Thesis).unwrap(), None);
    }

    #[test]
    fn kamen_messages_are_face_frames_and_invalid_ones_are_held_back() {
        let text = wire_message(&record(false), Format::Kamen)
            .unwrap()
            .unwrap();
        assert_eq!(
            kamen_protocol::parse_frame(&text).unwrap(),
            record(false).params
        );
        let mut bad = record(true);
        bad.params.legacy.as_mut().unwrap().gap = f32::NAN;
        assert!(
            wire_message(&bad, Format::Kamen)
                .unwrap_err()
                .contains("legacy.gap")
        );
    }
}
