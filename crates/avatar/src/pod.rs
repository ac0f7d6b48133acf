//! Numeric arrays as one run of bytes in the avatar's byte form ([`crate::Avatar::to_bytes`],
//! what the page's loader worker sends the page): element by element, serde makes a call or
//! two per number, which the first load pays in wasm's baseline tier (kamen.glb's 3.6 MB took
//! 28 ms to read back on the page), where a run of bytes is one copy. The worker and the page
//! run the same build on one machine, so the machine's byte order is the format's.
//!
//! For fields: `#[serde(with = "crate::pod")]` on a `Vec<T>` or `Arc<[T]>`, and
//! `crate::pod::option` on an `Option` of one, `T` being plain data (`bytemuck::Pod`).

use std::fmt;
use std::marker::PhantomData;

use bytemuck::Pod;
use serde::de::{self, Deserializer, Visitor};
use serde::{Deserialize, Serialize, Serializer};

pub(crate) fn serialize<S: Serializer, T: Pod>(
    values: &[T],
    serializer: S,
) -> Result<S::Ok, S::Error> {
    serializer.serialize_bytes(bytemuck::cast_slice(values))
}

pub(crate) fn deserialize<'de, D, C, T>(deserializer: D) -> Result<C, D::Error>
where
    D: Deserializer<'de>,
    C: FromIterator<T>,
    T: Pod,
{
    Ok(Collected::<C, T>::deserialize(deserializer)?.0)
}

/// A slice serialized as its bytes.
struct Run<'a, T>(&'a [T]);

impl<T: Pod> Serialize for Run<'_, T> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serialize(self.0, serializer)
    }
}

/// A collection read back from the bytes of its elements.
struct Collected<C, T>(C, PhantomData<T>);

impl<'de, C: FromIterator<T>, T: Pod> Deserialize<'de> for Collected<C, T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Elements<C, T>(PhantomData<(C, T)>);
        impl<C: FromIterator<T>, T: Pod> Visitor<'_> for Elements<C, T> {
            type Value = C;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(f, "bytes of {}-byte elements", size_of::<T>())
            }
            fn visit_bytes<E: de::Error>(self, bytes: &[u8]) -> Result<C, E> {
                let size = size_of::<T>();
                if size == 0 || !bytes.len().is_multiple_of(size) {
                    return Err(E::invalid_length(bytes.len(), &self));
                }
                // Read unaligned: the bytes sit wherever the format put them. An exact-size
                // iterator, so a Vec or an Arc<[T]> is allocated once.
                Ok(bytes
                    .chunks_exact(size)
                    .map(bytemuck::pod_read_unaligned)
                    .collect())
            }
        }
        let elements = deserializer.deserialize_bytes(Elements::<C, T>(PhantomData))?;
        Ok(Collected(elements, PhantomData))
    }
}

/// The same for an `Option` of an array.
pub(crate) mod option {
    use std::ops::Deref;

    use super::*;

    pub(crate) fn serialize<S, C, T>(values: &Option<C>, serializer: S) -> Result<S::Ok, S::Error>
    where
        S: Serializer,
        C: Deref<Target = [T]>,
        T: Pod,
    {
        match values {
            Some(values) => serializer.serialize_some(&Run(values)),
            None => serializer.serialize_none(),
        }
    }

    pub(crate) fn deserialize<'de, D, C, T>(deserializer: D) -> Result<Option<C>, D::Error>
    where
        D: Deserializer<'de>,
        C: FromIterator<T>,
        T: Pod,
    {
        Ok(Option::<Collected<C, T>>::deserialize(deserializer)?.map(|c| c.0))
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use glam::Vec3;
    use serde::{Deserialize, Serialize};

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Arrays {
        #[serde(with = "crate::pod")]
        positions: Arc<[Vec3]>,
        #[serde(with = "crate::pod")]
        indices: Vec<u32>,
        #[serde(with = "crate::pod::option")]
        uvs: Option<Arc<[[f32; 2]]>>,
        #[serde(with = "crate::pod::option")]
        none: Option<Vec<[u16; 4]>>,
        after: String,
    }

    #[test]
    fn arrays_read_back_as_written_and_cut_ones_are_refused() {
        let arrays = Arrays {
            positions: vec![
                Vec3::new(1.5, -2.0, 3.25),
                Vec3::new(f32::MIN, 0.0, f32::MAX),
            ]
            .into(),
            indices: vec![0, 1, u32::MAX, 70_000],
            uvs: Some(vec![[0.25, 0.75]].into()),
            none: None,
            after: "what follows still reads".into(),
        };
        let bytes = postcard::to_allocvec(&arrays).unwrap();
        // One length and the raw bytes per array: 24 + 16 + 8 bytes of data.
        assert!(bytes.len() < 24 + 16 + 8 + 40, "{}", bytes.len());
        assert_eq!(postcard::from_bytes::<Arrays>(&bytes).unwrap(), arrays);
        assert!(postcard::from_bytes::<Arrays>(&bytes[..bytes.len() - 30]).is_err());
        // 23 bytes are not a whole number of 12-byte vertices.
        let cut = serde::de::value::BytesDeserializer::<serde::de::value::Error>::new(&[0; 23]);
        let e = super::deserialize::<_, Vec<Vec3>, Vec3>(cut).unwrap_err();
        assert!(
            e.to_string()
                .contains("invalid length 23, expected bytes of 12-byte elements"),
            "{e}"
        );
    }
}
