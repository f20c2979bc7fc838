//! Output paths that cannot destroy an input: a command refuses to write over a file it reads, and two of its
//! outputs on one path.

use std::path::{Path, PathBuf};

use anyhow::bail;

/// The file `path` names, as well as it can be told before it exists: the canonical path when it exists, else the
/// canonical parent joined with the file name (so `a.npy` and `./dir/../a.npy` are one file).
fn identity(path: &Path) -> PathBuf {
    if let Ok(p) = path.canonicalize() {
        return p;
    }
    match (path.parent(), path.file_name()) {
        (Some(parent), Some(name)) => {
            let parent = if parent.as_os_str().is_empty() { Path::new(".") } else { parent };
            parent.canonicalize().map_or_else(|_| path.to_path_buf(), |p| p.join(name))
        }
        _ => path.to_path_buf(),
    }
}

/// Refuse when an output (`--flag`, path) is one of the inputs, or two outputs are one file.
pub fn check_distinct(inputs: &[(&str, &Path)], outputs: &[(&str, &Path)]) -> anyhow::Result<()> {
    let ins: Vec<(&str, PathBuf)> = inputs.iter().map(|(flag, p)| (*flag, identity(p))).collect();
    let mut outs: Vec<(&str, PathBuf)> = Vec::new();
    for (flag, path) in outputs {
        let id = identity(path);
        if let Some((in_flag, _)) = ins.iter().find(|(_, p)| *p == id) {
            bail!(
                "{flag} {} is the {in_flag} file: writing it would destroy the input; choose another output path",
                path.display()
            );
        }
        if let Some((other, _)) = outs.iter().find(|(_, p)| *p == id) {
            bail!("{flag} {} and {other} name the same file; give each output its own path", path.display());
        }
        outs.push((flag, id));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_output_on_an_input_or_on_another_output_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("f.npy");
        std::fs::write(&input, b"x").unwrap();
        let same = dir.path().join("sub/../f.npy");
        std::fs::create_dir_all(dir.path().join("sub")).unwrap();
        let e = check_distinct(&[("--features", &input)], &[("--out", &same)]).unwrap_err().to_string();
        assert!(e.contains("is the --features file"), "{e}");
        let a = dir.path().join("a.npy");
        let e = check_distinct(&[("--bvh", &input)], &[("--out", &a), ("--joints-out", &a)]).unwrap_err().to_string();
        assert!(e.contains("--joints-out") && e.contains("same file"), "{e}");
        let b = dir.path().join("b.npy");
        assert!(check_distinct(&[("--bvh", &input)], &[("--out", &a), ("--joints-out", &b)]).is_ok());
    }
}
