//! The rules every message must follow as a whole, checked on its exact bytes before it is read
//! into types: what a relay forwards is what was checked.
//!
//! serde reads a JSON object into a map or struct keeping the *last* value of a repeated key, and
//! skips unknown fields unseen; a consumer with another parser might read the *first* value, or
//! choke on an unknown field's size. So one pass over the text checks, at every depth:
//! - no key appears twice in one object;
//! - every string, key or value, known or unknown, is at most [`MAX_NAME_LEN`] bytes without
//!   control characters;
//! - every number is finite as an `f32` (the wire format's number type);
//! - objects and arrays nest at most [`MAX_DEPTH`] deep and hold at most [`MAX_ENTRIES`] entries.
//!
//! Unknown fields are thus accepted (a newer tracker may add some) but bounded like known ones.

use std::borrow::Cow;
use std::cell::RefCell;
use std::fmt;

use serde::de::{self, DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};

use crate::{MAX_NAME_LEN, ProtocolError, ValidationError};

/// Deepest nesting of objects and arrays (the message itself is level 1; kamen's frames use 3).
pub const MAX_DEPTH: usize = 8;
/// Most entries of one object or array (the size of `shapes`, the largest known group).
pub const MAX_ENTRIES: usize = crate::MAX_SHAPES;

/// What the top level of a well-formed message holds, for telling messages apart.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct TopLevel {
    pub has_version: bool,
    pub has_type: bool,
}

/// Checks `text` against the rules above; it must be one JSON object.
pub(crate) fn check(text: &str) -> Result<TopLevel, ProtocolError> {
    let context = Context::default();
    let mut deserializer = serde_json::Deserializer::from_str(text);
    let checked = Node {
        context: &context,
        path: Path::Root,
        depth: 0,
    }
    .deserialize(&mut deserializer)
    .and_then(|()| deserializer.end());
    match (checked, context.problem.into_inner()) {
        (_, Some(problem)) => Err(problem),
        (Err(err), None) => Err(err.into()),
        (Ok(()), None) => Ok(context.top.into_inner()),
    }
}

#[derive(Default)]
struct Context {
    /// The first rule broken; parsing stops there.
    problem: RefCell<Option<ProtocolError>>,
    top: RefCell<TopLevel>,
}

/// Where a value sits in the message, for naming it in errors (`shapes.jawOpen`, `gaze_l[1]`).
#[derive(Clone, Copy)]
enum Path<'a> {
    Root,
    Key(&'a Path<'a>, &'a str),
    Index(&'a Path<'a>, usize),
}

impl fmt::Display for Path<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Path::Root => Ok(()),
            Path::Key(Path::Root, key) => write!(f, "{}", Shown(key)),
            Path::Key(parent, key) => write!(f, "{parent}.{}", Shown(key)),
            Path::Index(parent, index) => write!(f, "{parent}[{index}]"),
        }
    }
}

/// The name of the field at `path` in an error; the message itself is `(message)`.
fn field_name(path: &Path) -> String {
    match path {
        Path::Root => "(message)".to_owned(),
        path => path.to_string(),
    }
}

/// A key as it appears in an error: an over-long or unprintable one is cut and escaped.
struct Shown<'a>(&'a str);

impl fmt::Display for Shown<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let key = self.0;
        if key.len() <= 24 && !key.chars().any(char::is_control) {
            return f.write_str(key);
        }
        let head: String = key.chars().take(16).collect();
        write!(f, "{}…", head.escape_debug())
    }
}

/// One value of the message being checked.
struct Node<'c, 'p> {
    context: &'c Context,
    path: Path<'p>,
    /// Containers this value is inside of.
    depth: usize,
}

impl Node<'_, '_> {
    fn fail<E: de::Error>(&self, problem: ProtocolError) -> E {
        self.context.problem.borrow_mut().get_or_insert(problem);
        // serde needs an error to stop; the problem recorded above is the one reported.
        E::custom("message rejected")
    }

    fn invalid<E: de::Error>(&self, path: &Path, problem: String) -> E {
        let field = field_name(path);
        self.fail(ProtocolError::Invalid(ValidationError { field, problem }))
    }

    fn check_text<E: de::Error>(&self, path: &Path, text: &str) -> Result<(), E> {
        if text.len() > MAX_NAME_LEN {
            let problem = format!("{} bytes, at most {MAX_NAME_LEN} allowed", text.len());
            return Err(self.invalid(path, problem));
        }
        if text.chars().any(char::is_control) {
            return Err(self.invalid(path, "contains control characters".into()));
        }
        Ok(())
    }

    /// The depth of this container's entries, if it may have any.
    fn enter<E: de::Error>(&self) -> Result<usize, E> {
        if self.depth == MAX_DEPTH {
            let problem = format!("nested deeper than {MAX_DEPTH} levels");
            return Err(self.too_complex(problem));
        }
        Ok(self.depth + 1)
    }

    fn too_complex<E: de::Error>(&self, problem: String) -> E {
        let field = field_name(&self.path);
        self.fail(ProtocolError::TooComplex(ValidationError {
            field,
            problem,
        }))
    }

    fn too_many<E: de::Error>(&self) -> E {
        self.too_complex(format!("more than {MAX_ENTRIES} entries"))
    }
}

impl<'de> DeserializeSeed<'de> for Node<'_, '_> {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<(), D::Error> {
        deserializer.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Node<'_, '_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_bool<E: de::Error>(self, _: bool) -> Result<(), E> {
        Ok(())
    }

    fn visit_i64<E: de::Error>(self, _: i64) -> Result<(), E> {
        Ok(())
    }

    fn visit_u64<E: de::Error>(self, _: u64) -> Result<(), E> {
        Ok(())
    }

    fn visit_f64<E: de::Error>(self, value: f64) -> Result<(), E> {
        // Also catches what is finite as f64 but not as f32 (1e300), as known fields do.
        if value.abs() <= f64::from(f32::MAX) {
            Ok(())
        } else {
            Err(self.invalid(&self.path, "not a finite number".into()))
        }
    }

    fn visit_str<E: de::Error>(self, value: &str) -> Result<(), E> {
        self.check_text(&self.path, value)
    }

    fn visit_unit<E: de::Error>(self) -> Result<(), E> {
        Ok(())
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let depth = self.enter()?;
        let mut index = 0;
        loop {
            let element = Node {
                context: self.context,
                path: Path::Index(&self.path, index),
                depth,
            };
            if seq.next_element_seed(element)?.is_none() {
                return Ok(());
            }
            index += 1;
            if index > MAX_ENTRIES {
                return Err(self.too_many());
            }
        }
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let depth = self.enter()?;
        let top = matches!(self.path, Path::Root);
        // Few keys per object: a linear scan beats hashing them.
        let mut keys: Vec<Cow<'de, str>> = Vec::new();
        while let Some(key) = map.next_key_seed(Key)? {
            let path = Path::Key(&self.path, &key);
            self.check_text(&path, &key)?;
            if keys.contains(&key) {
                let field = field_name(&path);
                return Err(self.fail(ProtocolError::DuplicateKey(field)));
            }
            if keys.len() == MAX_ENTRIES {
                return Err(self.too_many());
            }
            if top {
                let mut seen = self.context.top.borrow_mut();
                seen.has_version |= key == "v";
                seen.has_type |= key == "type";
            }
            map.next_value_seed(Node {
                context: self.context,
                path,
                depth,
            })?;
            keys.push(key);
        }
        Ok(())
    }
}

/// An object's key, borrowed from the message unless it had escapes.
struct Key;

impl<'de> DeserializeSeed<'de> for Key {
    type Value = Cow<'de, str>;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Self::Value, D::Error> {
        deserializer.deserialize_str(self)
    }
}

impl<'de> Visitor<'de> for Key {
    type Value = Cow<'de, str>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an object key")
    }

    fn visit_borrowed_str<E: de::Error>(self, key: &'de str) -> Result<Self::Value, E> {
        Ok(Cow::Borrowed(key))
    }

    fn visit_str<E: de::Error>(self, key: &str) -> Result<Self::Value, E> {
        Ok(Cow::Owned(key.to_owned()))
    }

    fn visit_string<E: de::Error>(self, key: String) -> Result<Self::Value, E> {
        Ok(Cow::Owned(key))
    }
}
