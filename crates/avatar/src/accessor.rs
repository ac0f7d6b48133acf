//! Reads glTF accessors of any component type (so `KHR_mesh_quantization` files work), with
//! byte strides, normalization and sparse substitution, bounds-checked.

use gltf::accessor::{DataType, sparse::IndexType};

use crate::LoadError;

fn component_size(data_type: DataType) -> usize {
    match data_type {
        DataType::I8 | DataType::U8 => 1,
        DataType::I16 | DataType::U16 => 2,
        DataType::U32 | DataType::F32 => 4,
    }
}

fn read_component(bytes: &[u8], data_type: DataType, normalized: bool) -> f64 {
    let raw = match data_type {
        DataType::I8 => bytes[0] as i8 as f64,
        DataType::U8 => bytes[0] as f64,
        DataType::I16 => i16::from_le_bytes([bytes[0], bytes[1]]) as f64,
        DataType::U16 => u16::from_le_bytes([bytes[0], bytes[1]]) as f64,
        DataType::U32 => u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as f64,
        DataType::F32 => f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as f64,
    };
    if !normalized {
        return raw;
    }
    match data_type {
        DataType::I8 => (raw / 127.0).max(-1.0),
        DataType::U8 => raw / 255.0,
        DataType::I16 => (raw / 32767.0).max(-1.0),
        DataType::U16 => raw / 65535.0,
        DataType::U32 => raw / u32::MAX as f64,
        DataType::F32 => raw,
    }
}

fn slice<'b>(
    buffers: &'b [Vec<u8>],
    view: &gltf::buffer::View,
    accessor_index: usize,
) -> Result<&'b [u8], LoadError> {
    let buffer = buffers
        .get(view.buffer().index())
        .ok_or_else(|| broken(accessor_index, "its buffer is missing"))?;
    view.offset()
        .checked_add(view.length())
        .and_then(|end| buffer.get(view.offset()..end))
        .ok_or_else(|| broken(accessor_index, "its buffer view lies outside the buffer"))
}

/// Whether `count` elements of `element` bytes, `stride` apart from `start`, lie within `len`
/// bytes (in checked arithmetic: counts come from the file).
fn fits(start: usize, count: usize, stride: usize, element: usize, len: usize) -> bool {
    count == 0
        || stride
            .checked_mul(count - 1)
            .and_then(|x| x.checked_add(start))
            .and_then(|x| x.checked_add(element))
            .is_some_and(|end| end <= len)
}

/// Most values an accessor without a buffer view (zeros, or sparse substitutions on zeros) may
/// declare: its size is not bounded by any data in the file.
const MAX_VALUES_WITHOUT_DATA: usize = 1 << 24;

fn broken(index: usize, problem: &str) -> LoadError {
    LoadError::Invalid(format!("accessor {index}: {problem}"))
}

/// All components of an accessor as `f64`, `count × components` values, element after element.
pub(crate) fn read(
    accessor: &gltf::Accessor,
    buffers: &[Vec<u8>],
) -> Result<(Vec<f64>, usize), LoadError> {
    let components = accessor.dimensions().multiplicity();
    let count = accessor.count();
    let data_type = accessor.data_type();
    let normalized = accessor.normalized();
    let size = component_size(data_type);
    let index = accessor.index();
    let total = count
        .checked_mul(components)
        .filter(|&total| accessor.view().is_some() || total <= MAX_VALUES_WITHOUT_DATA)
        .ok_or_else(|| {
            broken(
                index,
                &format!("declares {count} elements without their data"),
            )
        })?;
    // Bounds first: the allocation below is only as large as data the file really holds.
    let view = match accessor.view() {
        Some(view) => {
            let bytes = slice(buffers, &view, index)?;
            let stride = view.stride().unwrap_or(size * components);
            let start = accessor.offset();
            if !fits(start, count, stride, size * components, bytes.len()) {
                return Err(broken(index, "its data runs past the buffer view"));
            }
            Some((bytes, stride, start))
        }
        None => None,
    };
    let mut values = vec![0.0; total];
    if let Some((bytes, stride, start)) = view {
        for (element, chunk) in values.chunks_mut(components).enumerate() {
            let base = start + element * stride;
            for (c, value) in chunk.iter_mut().enumerate() {
                let at = base + c * size;
                *value = read_component(&bytes[at..at + size], data_type, normalized);
            }
        }
    }
    if let Some(sparse) = accessor.sparse() {
        let n = sparse.count();
        let indices = sparse.indices();
        let index_bytes = slice(buffers, &indices.view(), index)?;
        let index_size = match indices.index_type() {
            IndexType::U8 => 1,
            IndexType::U16 => 2,
            IndexType::U32 => 4,
        };
        let index_type = match indices.index_type() {
            IndexType::U8 => DataType::U8,
            IndexType::U16 => DataType::U16,
            IndexType::U32 => DataType::U32,
        };
        let value_bytes = slice(buffers, &sparse.values().view(), index)?;
        let index_start = indices.offset();
        let value_start = sparse.values().offset();
        if !fits(index_start, n, index_size, index_size, index_bytes.len())
            || !fits(
                value_start,
                n,
                components * size,
                components * size,
                value_bytes.len(),
            )
        {
            return Err(broken(index, "its sparse data runs past the buffer view"));
        }
        for i in 0..n {
            let at = index_start + i * index_size;
            let target =
                read_component(&index_bytes[at..at + index_size], index_type, false) as usize;
            if target >= count {
                return Err(broken(index, "a sparse index is out of range"));
            }
            for c in 0..components {
                let at = value_start + (i * components + c) * size;
                values[target * components + c] =
                    read_component(&value_bytes[at..at + size], data_type, normalized);
            }
        }
    }
    Ok((values, components))
}

/// An accessor as fixed-size `f32` elements; fails if it has another number of components.
pub(crate) fn read_f32<const N: usize>(
    accessor: &gltf::Accessor,
    buffers: &[Vec<u8>],
) -> Result<Vec<[f32; N]>, LoadError> {
    let (values, components) = read(accessor, buffers)?;
    if components != N {
        return Err(broken(
            accessor.index(),
            &format!("has {components} components, expected {N}"),
        ));
    }
    Ok(values
        .chunks_exact(N)
        .map(|c| std::array::from_fn(|i| c[i] as f32))
        .collect())
}

/// A scalar or vector integer accessor (indices, joints) as `u32`.
pub(crate) fn read_u32(
    accessor: &gltf::Accessor,
    buffers: &[Vec<u8>],
) -> Result<Vec<u32>, LoadError> {
    let (values, _) = read(accessor, buffers)?;
    Ok(values.into_iter().map(|v| v as u32).collect())
}
