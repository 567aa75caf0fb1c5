//! File writing that never leaves half a file behind, and private scratch folders.

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` through `path.partial` (written, flushed to disk, then renamed
/// over `path`), so a crash leaves either the old file or the new one, never a torn one.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension("partial");
    let mut file = std::fs::File::create(&tmp)?;
    file.write_all(bytes)?;
    file.sync_all()?;
    drop(file);
    std::fs::rename(&tmp, path)
}

/// A new folder under the system's temporary directory that only this user can enter
/// (created exclusively, mode 0700, its name `PREFIX` and random characters: nobody else can
/// make it first, guess it, or read what goes in it); removed with what it holds when
/// dropped.
pub fn private_temp_dir(prefix: &str) -> std::io::Result<tempfile::TempDir> {
    use std::os::unix::fs::PermissionsExt;
    tempfile::Builder::new()
        .prefix(prefix)
        .permissions(std::fs::Permissions::from_mode(0o700))
        .tempdir()
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_private_temp_dir_is_new_and_only_its_user_can_enter_it() {
        use std::os::unix::fs::PermissionsExt;
        let a = super::private_temp_dir("tactus-test-").unwrap();
        let b = super::private_temp_dir("tactus-test-").unwrap();
        assert_ne!(a.path(), b.path());
        let mode = std::fs::metadata(a.path()).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o700, "{mode:o}");
        let path = a.path().to_path_buf();
        drop(a);
        assert!(!path.exists());
    }

    #[test]
    fn replaces_the_file_whole_and_leaves_no_partial() {
        let dir = super::private_temp_dir("tactus-fsutil-").unwrap();
        let path = dir.path().join("out.json");
        super::write_atomically(&path, b"one").unwrap();
        super::write_atomically(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert!(!path.with_extension("partial").exists());
    }
}
