//! `.npy` reading and writing for `f32` arrays of any rank, through the `npyz` crate.
//!
//! Reading checks, each with its own message naming the file: the header, the dtype (only
//! little-endian float32), C order, truncated or over-long data, and (for the typed readers)
//! the shape and finiteness. Writing goes to a temporary file in the same directory and is renamed
//! into place, so an interrupted write never leaves a half-written array under the final name.

use std::fs;
use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};

use npyz::WriterBuilder;

use crate::array::{F32Array, Features, Joints};
use crate::error::{Error, NpyProblem, Result};

fn npy_err(path: &Path, problem: NpyProblem) -> Error {
    Error::Npy { path: path.to_path_buf(), problem }
}

/// The shape in a `.npy` header's dictionary, when it can be read as a tuple of integers (anything else is
/// left to npyz to report). npyz multiplies the dimensions without checking for overflow, so a hostile shape must
/// be caught before it reads the header.
fn header_shape(bytes: &[u8]) -> Option<Vec<u64>> {
    let (len, start): (usize, usize) = match bytes.get(6)? {
        1 => (usize::from(u16::from_le_bytes([*bytes.get(8)?, *bytes.get(9)?])), 10),
        2 | 3 => {
            let b = bytes.get(8..12)?;
            (u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize, 12)
        }
        _ => return None,
    };
    let dict = std::str::from_utf8(bytes.get(start..start.checked_add(len)?)?).ok()?;
    let after = &dict[dict.find("'shape'")? + "'shape'".len()..];
    let open = after.find('(')?;
    let close = open + after[open..].find(')')?;
    after[open + 1..close].split(',').map(str::trim).filter(|t| !t.is_empty()).map(|t| t.parse().ok()).collect()
}

/// Parse `.npy` bytes; `path` is used only in errors.
pub fn parse_f32(path: &Path, bytes: &[u8]) -> Result<F32Array> {
    if let Some(shape) = header_shape(bytes)
        && shape.iter().try_fold(4u64, |n, &d| n.checked_mul(d)).is_none_or(|b| b > isize::MAX as u64)
    {
        let shape = shape.iter().map(|&d| d as usize).collect();
        return Err(npy_err(path, NpyProblem::ShapeTooLarge { shape }));
    }
    let mut cursor = Cursor::new(bytes);
    let header = npyz::NpyHeader::from_reader(&mut cursor).map_err(|e| {
        // npyz quotes the whole header in some messages; one line of it is enough to say what is wrong.
        let message = e.to_string();
        let first = message.lines().next().unwrap_or_default();
        let mut short: String = first.chars().take(200).collect();
        if short.len() < message.len() {
            short.push_str(" ...");
        }
        npy_err(path, NpyProblem::Header(short))
    })?;
    let data_start = cursor.position();
    let file = npyz::NpyFile::with_header(header, &bytes[data_start as usize..]);
    let shape: Vec<usize> = file.shape().iter().map(|&d| d as usize).collect();
    let values = shape.iter().try_fold(1u64, |n, &d| n.checked_mul(d as u64));
    let Some(expected) = values.and_then(|n| n.checked_mul(4)).filter(|&b| b <= isize::MAX as u64) else {
        return Err(npy_err(path, NpyProblem::ShapeTooLarge { shape }));
    };
    match file.dtype() {
        npyz::DType::Plain(ts) if ts.to_string() == "<f4" => {}
        npyz::DType::Plain(ts) => return Err(npy_err(path, NpyProblem::Dtype { found: ts.to_string() })),
        other => return Err(npy_err(path, NpyProblem::Dtype { found: other.descr() })),
    }
    if file.order() == npyz::Order::Fortran && shape.iter().filter(|&&d| d > 1).count() > 1 {
        return Err(npy_err(path, NpyProblem::FortranOrder));
    }
    let found = bytes.len() as u64 - data_start;
    if found < expected {
        return Err(npy_err(path, NpyProblem::Truncated { shape, expected, found }));
    }
    if found > expected {
        return Err(npy_err(path, NpyProblem::TrailingBytes { shape, extra: found - expected }));
    }
    // The dtype is `<f4` and the length is exact, so decode the bytes directly (npyz's generic
    // reader is slow when m2dm-core is built without optimisation).
    let data: Vec<f32> =
        bytes[data_start as usize..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    Ok(F32Array { shape, data })
}

/// Read a float32 `.npy` file of any shape.
pub fn read_f32(path: &Path) -> Result<F32Array> {
    let bytes = fs::read(path).map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    parse_f32(path, &bytes)
}

/// Read a float32 `.npy` file and check that it has no NaN or infinite values.
pub fn read_f32_finite(path: &Path) -> Result<F32Array> {
    let a = read_f32(path)?;
    if let Some((index, value)) = a.first_non_finite() {
        return Err(npy_err(path, NpyProblem::NonFinite { index, value }));
    }
    Ok(a)
}

/// Read `(T, dim)` features, finite.
pub fn read_features(path: &Path, dim: usize) -> Result<Features> {
    let a = read_f32_finite(path)?;
    if a.shape.len() != 2 || a.shape[1] != dim {
        return Err(npy_err(path, NpyProblem::Shape { found: a.shape, expected: format!("(T, {dim})") }));
    }
    Ok(Features { dim, data: a.data })
}

/// Read `(T, joints, 3)` joint positions, finite.
pub fn read_joints(path: &Path, joints: usize) -> Result<Joints> {
    let a = read_f32_finite(path)?;
    if a.shape.len() != 3 || a.shape[1] != joints || a.shape[2] != 3 {
        return Err(npy_err(path, NpyProblem::Shape { found: a.shape, expected: format!("(T, {joints}, 3)") }));
    }
    Joints::from_array(a, joints, &path.display().to_string())
}

/// Read a `(dim,)` vector, finite (Mean.npy, Std.npy).
pub fn read_vector(path: &Path, dim: usize) -> Result<Vec<f32>> {
    let a = read_f32_finite(path)?;
    if a.shape != [dim] {
        return Err(npy_err(path, NpyProblem::Shape { found: a.shape, expected: format!("({dim},)") }));
    }
    Ok(a.data)
}

/// Serialise an array as `.npy` bytes.
pub fn to_bytes(shape: &[usize], data: &[f32]) -> Result<Vec<u8>> {
    let n: usize = shape.iter().product();
    if n != data.len() {
        return Err(Error::invalid("npy array", format!("shape {shape:?} holds {n} values, got {}", data.len())));
    }
    let shape64: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    let mut buf = Vec::with_capacity(128 + 4 * n);
    let io = |e: std::io::Error| Error::invalid("npy array", e.to_string());
    let mut w = npyz::WriteOptions::new().default_dtype().shape(&shape64).writer(&mut buf).begin_nd().map_err(io)?;
    w.extend(data.iter().copied()).map_err(io)?;
    w.finish().map_err(io)?;
    Ok(buf)
}

/// Write a float32 `.npy` file atomically (temporary file, then rename).
///
/// A NaN or infinite value is refused, naming its index: no command writes an array that its own readers
/// would reject.
pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        let index = F32Array { shape: shape.to_vec(), data: Vec::new() }.unravel(i);
        return Err(npy_err(path, NpyProblem::NotWritten { index, value: data[i] }));
    }
    let bytes = to_bytes(shape, data)?;
    write_atomic(path, &bytes)
}

/// Write `bytes` to `path` atomically: a temporary sibling file (`.NAME.tmpPID`), synced, then renamed over
/// `path`. When any step fails, the temporary file is removed and `path` is left as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let err = |source| Error::Write { path: path.to_path_buf(), source };
    let file_name = path.file_name().ok_or_else(|| Error::invalid(path.display().to_string(), "not a file path"))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp: PathBuf = path.with_file_name(tmp_name);
    let written = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)
    })();
    written.map_err(|e| {
        let _ = fs::remove_file(&tmp);
        err(e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(descr: &str, fortran: bool, shape: &str) -> Vec<u8> {
        let dict = format!(
            "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
            if fortran { "True" } else { "False" }
        );
        let mut h = dict.into_bytes();
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(b' ');
        }
        h.push(b'\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((h.len() as u16).to_le_bytes());
        out.extend(h);
        out
    }

    fn p() -> &'static Path {
        Path::new("clip.npy")
    }

    #[test]
    fn round_trip_any_rank() {
        for shape in [vec![5], vec![2, 3], vec![2, 2, 3], vec![0, 4]] {
            let n: usize = shape.iter().product();
            let data: Vec<f32> = (0..n).map(|i| i as f32 * 0.5 - 1.0).collect();
            let bytes = to_bytes(&shape, &data).unwrap();
            let a = parse_f32(p(), &bytes).unwrap();
            assert_eq!(a.shape, shape);
            assert_eq!(a.data, data);
        }
    }

    #[test]
    fn each_problem_has_its_own_message() {
        let mut f8 = header("<f8", false, "(2,)");
        f8.extend([0u8; 16]);
        let e = parse_f32(p(), &f8).unwrap_err();
        assert!(matches!(&e, Error::Npy { problem: NpyProblem::Dtype { found }, .. } if found == "<f8"), "{e}");
        assert!(e.to_string().starts_with("clip.npy: dtype"), "{e}");

        let mut fo = header("<f4", true, "(2, 3)");
        fo.extend([0u8; 24]);
        assert!(matches!(parse_f32(p(), &fo), Err(Error::Npy { problem: NpyProblem::FortranOrder, .. })));

        let mut short = header("<f4", false, "(2, 3)");
        short.extend([0u8; 20]);
        let e = parse_f32(p(), &short).unwrap_err();
        assert!(matches!(&e, Error::Npy { problem: NpyProblem::Truncated { expected: 24, found: 20, .. }, .. }), "{e}");

        let mut long = header("<f4", false, "(2,)");
        long.extend([0u8; 12]);
        assert!(matches!(
            parse_f32(p(), &long),
            Err(Error::Npy { problem: NpyProblem::TrailingBytes { extra: 4, .. }, .. })
        ));

        let e = parse_f32(p(), b"hello world, not numpy").unwrap_err();
        assert!(matches!(e, Error::Npy { problem: NpyProblem::Header(_), .. }), "{e}");
    }

    #[test]
    fn typed_readers_check_shape_and_finiteness() {
        let dir = std::env::temp_dir().join(format!("m2dm-npy-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.npy");
        write_f32(&path, &[3, 4], &[0.0; 12]).unwrap();
        assert_eq!(read_features(&path, 4).unwrap().frames(), 3);
        let e = read_features(&path, 263).unwrap_err();
        assert!(matches!(&e, Error::Npy { problem: NpyProblem::Shape { .. }, .. }), "{e}");
        assert!(e.to_string().contains("f.npy"), "{e}");

        let mut data = vec![0.0; 12];
        data[6] = f32::NAN;
        fs::write(&path, to_bytes(&[3, 4], &data).unwrap()).unwrap();
        let e = read_features(&path, 4).unwrap_err();
        assert!(
            matches!(&e, Error::Npy { problem: NpyProblem::NonFinite { index, .. }, .. } if index == &vec![1, 2]),
            "{e}"
        );

        let e = read_f32(&dir.join("missing.npy")).unwrap_err();
        assert!(matches!(e, Error::Read { .. }));
        assert!(e.to_string().contains("missing.npy"));
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn impossible_shapes_and_unparsable_headers_get_one_short_line() {
        let mut huge = header("<f4", false, "(4611686018427387904, 4611686018427387904)");
        huge.extend([0u8; 8]);
        let e = parse_f32(p(), &huge).unwrap_err();
        assert!(matches!(e, Error::Npy { problem: NpyProblem::ShapeTooLarge { .. }, .. }), "{e}");
        assert!(e.to_string().contains("impossibly large"), "{e}");

        let mut garbage = b"\x93NUMPY\x01\x00".to_vec();
        let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({}), }}", "7, ".repeat(1500));
        garbage.extend((dict.len() as u16).to_le_bytes());
        garbage.extend(dict.bytes());
        let e = parse_f32(p(), &garbage).unwrap_err().to_string();
        assert!(e.len() < 400, "{} bytes: {e}", e.len());
    }

    #[test]
    fn non_finite_values_are_never_written_and_failed_writes_leave_no_temporary() {
        let dir = std::env::temp_dir().join(format!("m2dm-npy-w-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.npy");
        let e = write_f32(&path, &[2, 2], &[0.0, 1.0, f32::INFINITY, 0.0]).unwrap_err();
        assert!(matches!(&e, Error::Npy { problem: NpyProblem::NotWritten { index, .. }, .. } if index == &vec![1, 0]));
        assert!(!path.exists());
        // The rename fails (a directory is in the way): neither the target nor a temporary is left.
        fs::create_dir_all(path.join("x")).unwrap();
        assert!(write_f32(&path, &[1], &[1.0]).is_err());
        let names: Vec<String> =
            fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        assert_eq!(names, vec!["f.npy".to_owned()]);
        fs::remove_dir_all(&dir).unwrap();
    }
}
