//! Recording (`--jsonl`: one [`RecordedFrame`] per line, landmarks and parameters, lossless)
//! and reading recordings back for `--replay`.

use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use kamen_protocol::RecordedFrame;

use crate::error::TrackerError;

pub struct JsonlWriter {
    out: BufWriter<Box<dyn Write + Send>>,
    /// Standard output feeds other programs live: flush each line.
    flush_each: bool,
    name: String,
}

impl JsonlWriter {
    /// `-` is standard output.
    pub fn create(path: &Path) -> Result<Self, TrackerError> {
        if path == Path::new("-") {
            return Ok(JsonlWriter {
                out: BufWriter::new(Box::new(io::stdout())),
                flush_each: true,
                name: "standard output".into(),
            });
        }
        let file = File::create(path).map_err(|e| TrackerError::Output {
            what: format!("--jsonl {}", path.display()),
            reason: e.to_string(),
        })?;
        Ok(JsonlWriter {
            out: BufWriter::with_capacity(1 << 16, Box::new(file)),
            flush_each: false,
            name: path.display().to_string(),
        })
    }

    pub fn write(&mut self, frame: &RecordedFrame) -> Result<(), TrackerError> {
        let result = serde_json::to_writer(&mut self.out, frame)
            .map_err(io::Error::from)
            .and_then(|()| self.out.write_all(b"\n"))
            .and_then(|()| {
                if self.flush_each {
                    self.out.flush()
                } else {
                    Ok(())
                }
            });
        result.map_err(|e| self.error(e))
    }

    pub fn finish(mut self) -> Result<(), TrackerError> {
        self.out.flush().map_err(|e| self.error(e))
    }

    fn error(&self, e: io::Error) -> TrackerError {
        TrackerError::Output {
            what: format!("writing JSONL to {}", self.name),
            reason: e.to_string(),
        }
    }
}

/// Reads a recording line by line.
pub struct Recording {
    path: PathBuf,
    lines: io::Lines<BufReader<File>>,
    line: usize,
}

impl Recording {
    pub fn open(path: &Path) -> Result<Self, TrackerError> {
        let file = File::open(path).map_err(|e| match e.kind() {
            io::ErrorKind::NotFound => TrackerError::MissingFile(path.to_path_buf()),
            _ => TrackerError::Recording {
                path: path.to_path_buf(),
                line: 0,
                reason: e.to_string(),
            },
        })?;
        Ok(Recording {
            path: path.to_path_buf(),
            lines: BufReader::new(file).lines(),
            line: 0,
        })
    }

    fn error(&self, reason: String) -> TrackerError {
        TrackerError::Recording {
            path: self.path.clone(),
            line: self.line,
            reason,
        }
    }
}

impl Iterator for Recording {
    type Item = Result<RecordedFrame, TrackerError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            self.line += 1;
            let text = match self.lines.next()? {
                Ok(text) => text,
                Err(e) => return Some(Err(self.error(e.to_string()))),
            };
            if text.trim().is_empty() {
                continue;
            }
            return Some(parse_line(&text).map_err(|reason| self.error(reason)));
        }
    }
}

/// One recording line: a recorded frame whose parameters are a valid face frame.
pub fn parse_line(text: &str) -> Result<RecordedFrame, String> {
    let frame: RecordedFrame =
        serde_json::from_str(text).map_err(|e| format!("not a recorded frame: {e}"))?;
    frame
        .params
        .validate()
        .map_err(|e| format!("invalid face frame: {e}"))?;
    Ok(frame)
}

#[cfg(test)]
mod tests {
    use super::*;
    use kamen_protocol::{Eyes, FaceFrame};

    fn recorded(i: u64) -> RecordedFrame {
        let mut params = FaceFrame::new(i, 1_000_000 + i * 40_000, "rec");
        params.face = i.is_multiple_of(2);
        params.eyes = Some(Eyes {
            blink_l: 0.1 + i as f32 / 7.0,
            ..Eyes::default()
        });
        RecordedFrame {
            frame: i,
            t_us: params.t_us,
            face: params.face,
            landmarks: params.face.then(|| {
                (0..478)
                    .map(|k| [k as f32 * 0.3, 1.0 / 3.0, -0.1])
                    .collect()
            }),
            blendshapes: None,
            params,
            clock: None,
        }
    }

    #[test]
    fn a_recording_reads_back_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.jsonl");
        let mut writer = JsonlWriter::create(&path).unwrap();
        let frames: Vec<_> = (0..5).map(recorded).collect();
        for f in &frames {
            writer.write(f).unwrap();
        }
        writer.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 5);
        let back: Vec<_> = Recording::open(&path)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(
            back, frames,
            "f32 values survive the JSON round trip bit for bit"
        );
    }

    #[test]
    fn bad_lines_are_reported_with_their_number() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.jsonl");
        let good = serde_json::to_string(&recorded(0)).unwrap();
        std::fs::write(&path, format!("{good}\n\n{{\"frame\": 1}}\n")).unwrap();
        let results: Vec<_> = Recording::open(&path).unwrap().collect();
        assert!(results[0].is_ok());
        let err = results[1].as_ref().unwrap_err().to_string();
        assert!(
            err.contains("bad.jsonl:3:") && err.contains("not a recorded frame"),
            "{err}"
        );

        let mut nan = recorded(0);
        nan.params.eyes.as_mut().unwrap().blink_l = 3.0;
        let err = parse_line(&serde_json::to_string(&nan).unwrap()).unwrap_err();
        assert!(err.contains("eyes.blink_l"), "{err}");
    }

    #[test]
    fn a_missing_recording_is_a_missing_file() {
        assert!(matches!(
            Recording::open(Path::new("/no/such/rec.jsonl")),
            Err(TrackerError::MissingFile(_))
        ));
    }
}
