//! Content fingerprints of files, so that a run can tell whether what it was started with has changed.
//!
//! A fingerprint is `fnv1a64w:HEX:LEN`: FNV-1a (64-bit) over the file's bytes taken as little-endian 64-bit words
//! (the last word zero-padded), then its length in bytes. It detects edits, truncations and swapped files; it is
//! not a cryptographic hash and does not defend against a file crafted to collide. Words instead of bytes make it
//! eight times faster than byte-wise FNV, so fingerprinting a 100 MB model takes a fraction of a second.

use std::path::Path;

use crate::error::{Error, Result};

const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const PRIME: u64 = 0x0000_0100_0000_01b3;

/// The fingerprint of `bytes`.
pub fn of_bytes(bytes: &[u8]) -> String {
    let mut h = OFFSET;
    let mut words = bytes.chunks_exact(8);
    for w in &mut words {
        let mut a = [0u8; 8];
        a.copy_from_slice(w);
        h = (h ^ u64::from_le_bytes(a)).wrapping_mul(PRIME);
    }
    let rest = words.remainder();
    if !rest.is_empty() {
        let mut a = [0u8; 8];
        a[..rest.len()].copy_from_slice(rest);
        h = (h ^ u64::from_le_bytes(a)).wrapping_mul(PRIME);
    }
    format!("fnv1a64w:{h:016x}:{}", bytes.len())
}

/// The fingerprint of the file at `path`.
pub fn of_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    Ok(of_bytes(&bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn any_change_of_content_or_length_changes_the_fingerprint() {
        let base = of_bytes(b"0123456789abcdef-tail");
        assert_eq!(base, of_bytes(b"0123456789abcdef-tail"));
        assert!(base.starts_with("fnv1a64w:") && base.ends_with(":21"), "{base}");
        assert_ne!(base, of_bytes(b"0123456789abcdef-tai1"), "last partial word");
        assert_ne!(base, of_bytes(b"1123456789abcdef-tail"), "first word");
        assert_ne!(base, of_bytes(b"0123456789abcdef-tail\0"), "a trailing zero byte changes the length");
        assert_ne!(of_bytes(b""), of_bytes(b"\0"));
    }

    #[test]
    fn the_algorithm_is_pinned() {
        // Every run records fingerprints; a change here would make each of them look edited. The value was
        // computed independently (Python, the same definition) for the HumanML3D Mean.npy fixture.
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/humanml3d/Mean.npy");
        assert_eq!(of_file(&path).unwrap(), "fnv1a64w:1930985db1f4ac33:1180");
    }
}
