//! Where a recording file goes: checking the target, the temporary file beside it, and the
//! rename that puts a finished recording in place.

use std::ffi::OsString;
use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::os::unix::fs::{FileTypeExt, MetadataExt};
use std::path::{Path, PathBuf};

use super::RecordError;

/// Suffix of the temporary file a recording is written to (see [`partial_path`]).
pub const PARTIAL_SUFFIX: &str = ".partial";

/// Where a recording will be written, checked by [`prepare_output`].
///
/// The recorder writes to [`OutputPlan::partial`], a hidden file beside the target, and
/// renames it to [`OutputPlan::target`] only once the file is complete and synced to disk.
/// Until then an existing file at the target is untouched; after a crash or a write failure
/// the partial file is what remains (read it with [`scan_recording`](super::scan_recording)
/// or [`recover_recording`](super::recover_recording)).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputPlan {
    requested: PathBuf,
    target: PathBuf,
    partial: PathBuf,
    replaces: bool,
}

impl OutputPlan {
    /// The path as the caller gave it (for messages).
    pub fn requested(&self) -> &Path {
        &self.requested
    }

    /// The canonical path the finished recording is renamed to: the canonical directory
    /// joined with the file name.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// The temporary file written while recording: `.<file name>.<pid>.partial` in the
    /// target's directory ([`partial_path`]).
    pub fn partial(&self) -> &Path {
        &self.partial
    }

    /// True when a regular file exists at the target now; a finished recording replaces it
    /// (the CLI says "replaced existing file").
    pub fn replaces_existing(&self) -> bool {
        self.replaces
    }
}

/// The temporary file that a recording to `target` made by process `pid` is written to:
/// `.<file name>.<pid>.partial` in the same directory. Hidden, so it is not mistaken for a
/// finished recording; with the pid, so two processes recording to the same path do not
/// write into one file. After a crash (SIGKILL, power loss, a signal without a handler) this
/// file holds every chunk that was complete.
///
/// `target` should be a file path (as [`OutputPlan::target`]); without a file name the
/// partial name is built from `recording`.
pub fn partial_path(target: &Path, pid: u32) -> PathBuf {
    let mut name = OsString::from(".");
    name.push(target.file_name().unwrap_or("recording".as_ref()));
    name.push(format!(".{pid}{PARTIAL_SUFFIX}"));
    target.with_file_name(name)
}

/// Checks that a recording may be written to `path` and plans where it goes.
///
/// What a careful tool does with each kind of target, and what this does:
/// - **Missing file in an existing directory**: fine; the recording appears there when done.
/// - **Existing regular file**: replaced when the recording is complete
///   ([`OutputPlan::replaces_existing`] is true so the caller can say so); an input file is
///   refused, see below. The rename replaces the directory entry: the new file has the
///   default permissions, and other hard links to the old file keep the old content.
/// - **One of `inputs`** (e.g. the scenario file the run reads): refused
///   ([`RecordError::OutputIsInput`]), compared by canonical path and, for existing files,
///   by device and inode, so a hard link or a `dir/../` spelling is caught too. Inputs that
///   do not exist on disk (e.g. `builtin:bottle`) are skipped.
/// - **Symbolic link**: refused ([`RecordError::OutputIsSymlink`]). Writing through it
///   would replace whatever file it points to, which may be far from where the user looks;
///   renaming over it would silently turn the link into a file. The error names the link's
///   destination, so the user can pass that path (or remove the link). Symbolic links in the
///   *directories* of the path are resolved as usual.
/// - **Directory, device, FIFO or socket** (`/dev/null` included): refused
///   ([`RecordError::OutputNotRegular`]); to not record, do not ask for a recording.
/// - **Missing directory, or a path without a file name**: refused
///   ([`RecordError::OutputDirectory`], [`RecordError::OutputNotRegular`]).
///
/// Nothing is created here; [`Recorder::create_at`](super::Recorder::create_at) creates the
/// partial file.
pub fn prepare_output(path: &Path, inputs: &[&Path]) -> Result<OutputPlan, RecordError> {
    let Some(name) = path.file_name() else {
        return Err(RecordError::OutputNotRegular {
            path: path.to_path_buf(),
            kind: "path without a file name",
        });
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let dir_canon = dir
        .canonicalize()
        .map_err(|source| RecordError::OutputDirectory {
            path: path.to_path_buf(),
            dir: dir.to_path_buf(),
            source,
        })?;
    if !dir_canon.is_dir() {
        return Err(RecordError::OutputDirectory {
            path: path.to_path_buf(),
            dir: dir.to_path_buf(),
            source: io::Error::new(io::ErrorKind::NotADirectory, "not a directory"),
        });
    }
    let target = dir_canon.join(name);
    let existing = match target.symlink_metadata() {
        Ok(m) => Some(m),
        Err(e) if e.kind() == io::ErrorKind::NotFound => None,
        Err(source) => {
            return Err(RecordError::Create {
                path: path.to_path_buf(),
                source,
            });
        }
    };
    if let Some(m) = &existing {
        let ft = m.file_type();
        if ft.is_symlink() {
            let points_to = std::fs::read_link(&target).unwrap_or_default();
            return Err(RecordError::OutputIsSymlink {
                path: path.to_path_buf(),
                points_to,
            });
        }
        if !ft.is_file() {
            let kind = if ft.is_dir() {
                "directory"
            } else if ft.is_char_device() || ft.is_block_device() {
                "device"
            } else if ft.is_fifo() {
                "FIFO"
            } else if ft.is_socket() {
                "socket"
            } else {
                "special file"
            };
            return Err(RecordError::OutputNotRegular {
                path: path.to_path_buf(),
                kind,
            });
        }
    }
    for input in inputs {
        // The same file if device and inode agree (hard links and other spellings of the
        // path included). A missing target cannot be an input, and an input that is not on
        // disk cannot be overwritten.
        let same = match (&existing, input.metadata()) {
            (Some(out), Ok(inp)) => out.dev() == inp.dev() && out.ino() == inp.ino(),
            _ => false,
        };
        if same {
            return Err(RecordError::OutputIsInput {
                path: path.to_path_buf(),
                input: input.to_path_buf(),
            });
        }
    }
    Ok(OutputPlan {
        requested: path.to_path_buf(),
        partial: partial_path(&target, std::process::id()),
        target,
        replaces: existing.is_some(),
    })
}

/// Creates the plan's partial file (refusing one that exists) for the writer thread.
pub(crate) fn create_partial(plan: &OutputPlan) -> Result<BufWriter<File>, RecordError> {
    let file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&plan.partial)
        .map_err(|source| {
            if source.kind() == io::ErrorKind::AlreadyExists {
                RecordError::PartialExists {
                    partial: plan.partial.clone(),
                    target: plan.target.clone(),
                }
            } else {
                RecordError::Create {
                    path: plan.partial.clone(),
                    source,
                }
            }
        })?;
    Ok(BufWriter::with_capacity(1 << 16, file))
}

/// Puts a finished recording in place: flush, fsync the file, rename it over the target,
/// fsync the directory so the rename itself survives a power loss.
pub(crate) fn commit(plan: &OutputPlan, out: &mut BufWriter<File>) -> Result<(), RecordError> {
    let fail = |source: io::Error| RecordError::Commit {
        partial: plan.partial.clone(),
        target: plan.target.clone(),
        source,
    };
    out.flush().map_err(fail)?;
    out.get_ref().sync_all().map_err(fail)?;
    std::fs::rename(&plan.partial, &plan.target).map_err(fail)?;
    if let Some(dir) = plan.target.parent() {
        File::open(dir).and_then(|d| d.sync_all()).map_err(fail)?;
    }
    Ok(())
}
