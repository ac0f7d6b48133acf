//! Reads glTF accessors of any component type (so `KHR_mesh_quantization` files work), with
//! byte strides, normalization and sparse substitution, bounds-checked, straight into the typed
//! array the caller keeps; every array is charged to the file's [`Budget`] before it exists.

use gltf::accessor::{DataType, sparse::IndexType};

use crate::LoadError;
use crate::budget::Budget;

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

fn type_name(components: usize) -> &'static str {
    match components {
        1 => "SCALAR",
        2 => "VEC2",
        3 => "VEC3",
        4 => "VEC4",
        9 => "MAT3",
        16 => "MAT4",
        _ => "values",
    }
}

/// The `count` elements of an accessor with `N` components, each turned into a `T` by
/// `convert` (given the components as `f64`, exact for every glTF component type).
pub(crate) fn decode<T, const N: usize>(
    accessor: &gltf::Accessor,
    buffers: &[Vec<u8>],
    budget: &mut Budget,
    convert: impl Fn([f64; N]) -> T,
) -> Result<Vec<T>, LoadError> {
    let components = accessor.dimensions().multiplicity();
    let index = accessor.index();
    if components != N {
        return Err(broken(
            index,
            &format!("has {components} components, expected {N}"),
        ));
    }
    let count = accessor.count();
    let data_type = accessor.data_type();
    let normalized = accessor.normalized();
    let size = component_size(data_type);
    count
        .checked_mul(components)
        .filter(|&total| accessor.view().is_some() || total <= MAX_VALUES_WITHOUT_DATA)
        .ok_or_else(|| {
            broken(
                index,
                &format!("declares {count} elements without their data"),
            )
        })?;
    // Bounds first: nothing is allocated for data the file does not hold.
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
    budget.charge_array::<T>(count, || {
        format!("accessor {index} ({count} × {})", type_name(components))
    })?;
    let element = |bytes: &[u8], base: usize| -> [f64; N] {
        std::array::from_fn(|c| {
            let at = base + c * size;
            read_component(&bytes[at..at + size], data_type, normalized)
        })
    };
    let mut values: Vec<T> = match view {
        Some((bytes, stride, start)) => (0..count)
            .map(|e| convert(element(bytes, start + e * stride)))
            .collect(),
        None => (0..count).map(|_| convert([0.0; N])).collect(),
    };
    if let Some(sparse) = accessor.sparse() {
        let n = sparse.count();
        let indices = sparse.indices();
        let index_bytes = slice(buffers, &indices.view(), index)?;
        let (index_size, index_type) = match indices.index_type() {
            IndexType::U8 => (1, DataType::U8),
            IndexType::U16 => (2, DataType::U16),
            IndexType::U32 => (4, DataType::U32),
        };
        let value_bytes = slice(buffers, &sparse.values().view(), index)?;
        let index_start = indices.offset();
        let value_start = sparse.values().offset();
        let element_size = components * size;
        if !fits(index_start, n, index_size, index_size, index_bytes.len())
            || !fits(
                value_start,
                n,
                element_size,
                element_size,
                value_bytes.len(),
            )
        {
            return Err(broken(index, "its sparse data runs past the buffer view"));
        }
        for i in 0..n {
            let at = index_start + i * index_size;
            let target =
                read_component(&index_bytes[at..at + index_size], index_type, false) as usize;
            let slot = values
                .get_mut(target)
                .ok_or_else(|| broken(index, "a sparse index is out of range"))?;
            *slot = convert(element(value_bytes, value_start + i * element_size));
        }
    }
    Ok(values)
}

/// An accessor as `N` `f32` components per element.
pub(crate) fn read_f32<const N: usize>(
    accessor: &gltf::Accessor,
    buffers: &[Vec<u8>],
    budget: &mut Budget,
) -> Result<Vec<[f32; N]>, LoadError> {
    decode(accessor, buffers, budget, |v: [f64; N]| v.map(|x| x as f32))
}

/// A scalar integer accessor (indices) as `u32`.
pub(crate) fn read_u32(
    accessor: &gltf::Accessor,
    buffers: &[Vec<u8>],
    budget: &mut Budget,
) -> Result<Vec<u32>, LoadError> {
    decode(accessor, buffers, budget, |[v]: [f64; 1]| v as u32)
}
