//! Where commands write. Every command's product goes to the path of its `--out` flag (a
//! file or a folder), and a product already there is replaced only with `--force`, so
//! nothing a user made is overwritten by a rerun. Run folders are the one other kind of
//! output (`--run`, with `--resume`).

use std::path::{Path, PathBuf};

/// A command's output is already on disk and `--force` was not given.
#[derive(Debug, thiserror::Error)]
#[error("{} already exists: pass --force to replace it, or choose another --out", .0.display())]
pub struct OutputExists(pub PathBuf);

/// Refuses to replace any of `paths` (what a command is about to write) unless `force`;
/// the error names the first that exists.
pub fn check_fresh<P: AsRef<Path>>(
    paths: impl IntoIterator<Item = P>,
    force: bool,
) -> Result<(), OutputExists> {
    if force {
        return Ok(());
    }
    match paths.into_iter().find(|p| p.as_ref().exists()) {
        Some(p) => Err(OutputExists(p.as_ref().to_path_buf())),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_existing_output_is_refused_by_name_unless_forced() {
        let dir = std::env::temp_dir().join(format!("macaw-output-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (new, old) = (dir.join("new.json"), dir.join("old.json"));
        std::fs::write(&old, "x").unwrap();
        assert!(check_fresh([&new], false).is_ok());
        let e = check_fresh([&new, &old], false).unwrap_err();
        assert_eq!(e.0, old);
        assert!(e
            .to_string()
            .contains("old.json already exists: pass --force"));
        assert!(check_fresh([&new, &old], true).is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
