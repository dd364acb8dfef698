//! Consistent whole-store backups: the [`Backup`] capability and the file
//! format, which knows nothing of what the records mean.
//!
//! A backup is every record of every tree of the store at one point in time:
//!
//! ```text
//! header   magic "APBACKUP" | format u32 | layout version u32 | trees u32 | records u64
//! tree     name frame | records u64        (once per tree, in name order)
//! record   key frame | value frame         (that many, in key order)
//! trailer  SHA-256 of every byte before it
//! ```
//!
//! A frame is a u32 length and that many bytes; integers are little-endian.
//! Being generic over records, a backup carries record kinds added after it
//! was written (run records, say) without a format change.

use std::io::{self, BufReader, Read, Write};
use std::path::PathBuf;

use sha2::{Digest, Sha256};

use super::StoreError;

pub const MAGIC: &[u8; 8] = b"APBACKUP";
pub const FORMAT_VERSION: u32 = 1;

/// A store that can write a consistent snapshot of itself.
pub trait Backup: Send + Sync + 'static {
    /// Writes every record of the store, as of one moment during the call,
    /// to `out`. Writers wait while the records are gathered, not while they
    /// are written out.
    fn backup(&self, out: &mut dyn Write) -> Result<BackupSummary, StoreError>;
}

/// What a backup holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BackupSummary {
    pub layout_version: u32,
    pub records: u64,
    pub bytes: u64,
}

/// A backup file that cannot be read or restored.
#[derive(Debug, thiserror::Error)]
pub enum BackupFileError {
    #[error("not an action-priors backup (no APBACKUP header)")]
    NotABackup,
    #[error("backup format {0} is not supported (this build reads format {FORMAT_VERSION})")]
    UnsupportedFormat(u32),
    #[error("the backup ends early while reading {0}: it is truncated or corrupt")]
    Truncated(&'static str),
    #[error("the backup is corrupt: {0}")]
    Corrupt(String),
    #[error(
        "the backup holds store layout {found}, newer than this build supports ({supported}); upgrade action-priors"
    )]
    UnsupportedLayout { found: u32, supported: u32 },
    #[error("{} is not empty; restore into an empty data directory, or force it", .0.display())]
    NotEmpty(PathBuf),
    #[error(
        "the database already holds domains or runs; restore into an empty database, or force it"
    )]
    DatabaseNotEmpty,
    #[error("backup i/o failed: {0}")]
    Io(#[from] io::Error),
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// Every record of a store: the trees in name order, each tree's records in
/// key order. `B` is borrowed store bytes when writing, owned when reading.
pub(crate) struct Snapshot<B> {
    pub layout_version: u32,
    pub trees: Vec<Tree<B>>,
}

pub(crate) struct Tree<B> {
    pub name: B,
    pub records: Vec<(B, B)>,
}

impl<B> Snapshot<B> {
    fn records(&self) -> u64 {
        self.trees.iter().map(|t| t.records.len() as u64).sum()
    }
}

/// Writes `snapshot` in the backup format, flushing `out` at the end.
pub(crate) fn write<B: AsRef<[u8]>>(
    snapshot: &Snapshot<B>,
    out: &mut dyn Write,
) -> io::Result<BackupSummary> {
    let mut out = Hashing::new(out);
    out.write_all(MAGIC)?;
    out.write_all(&FORMAT_VERSION.to_le_bytes())?;
    out.write_all(&snapshot.layout_version.to_le_bytes())?;
    out.write_all(&frame_len(snapshot.trees.len())?.to_le_bytes())?;
    out.write_all(&snapshot.records().to_le_bytes())?;
    for tree in &snapshot.trees {
        write_frame(&mut out, tree.name.as_ref())?;
        out.write_all(&(tree.records.len() as u64).to_le_bytes())?;
        for (key, value) in &tree.records {
            write_frame(&mut out, key.as_ref())?;
            write_frame(&mut out, value.as_ref())?;
        }
    }
    let digest = out.hasher.finalize_reset();
    out.inner.write_all(&digest)?;
    out.inner.flush()?;
    Ok(BackupSummary {
        layout_version: snapshot.layout_version,
        records: snapshot.records(),
        bytes: out.bytes + digest.len() as u64,
    })
}

/// Reads a whole backup, checking its framing, counts and checksum; nothing
/// of it is returned unless all of it is sound.
pub(crate) fn read(
    input: &mut dyn Read,
) -> Result<(Snapshot<Vec<u8>>, BackupSummary), BackupFileError> {
    let mut input = Hashing::new(BufReader::new(input));
    let mut magic = [0; 8];
    read_exact(&mut input, &mut magic, "the header")?;
    if &magic != MAGIC {
        return Err(BackupFileError::NotABackup);
    }
    let format = read_u32(&mut input, "the header")?;
    if format != FORMAT_VERSION {
        return Err(BackupFileError::UnsupportedFormat(format));
    }
    let layout_version = read_u32(&mut input, "the header")?;
    let tree_count = read_u32(&mut input, "the header")?;
    let record_count = read_u64(&mut input, "the header")?;
    // Counts are not trusted for allocation: a corrupt one must fail on
    // reading, not on reserving.
    let mut trees = Vec::new();
    for _ in 0..tree_count {
        let name = read_frame(&mut input, "a tree name")?;
        let count = read_u64(&mut input, "a tree header")?;
        let mut records = Vec::new();
        for _ in 0..count {
            let key = read_frame(&mut input, "a record key")?;
            let value = read_frame(&mut input, "a record value")?;
            records.push((key, value));
        }
        trees.push(Tree { name, records });
    }
    let computed = input.hasher.finalize_reset();
    let mut stored = [0; 32];
    read_exact(&mut input.inner, &mut stored, "the checksum")?;
    if stored[..] != computed[..] {
        return Err(BackupFileError::Corrupt(
            "the checksum does not match".into(),
        ));
    }
    if input.inner.read(&mut [0])? != 0 {
        return Err(BackupFileError::Corrupt("bytes after the checksum".into()));
    }
    let snapshot = Snapshot {
        layout_version,
        trees,
    };
    let records = snapshot.records();
    if records != record_count {
        return Err(BackupFileError::Corrupt(format!(
            "the header counts {record_count} records, the trees {records}"
        )));
    }
    let summary = BackupSummary {
        layout_version,
        records,
        bytes: input.bytes + stored.len() as u64,
    };
    Ok((snapshot, summary))
}

/// Checks a backup end to end without restoring it.
pub fn verify(input: &mut dyn Read) -> Result<BackupSummary, BackupFileError> {
    Ok(read(input)?.1)
}

fn frame_len(len: usize) -> io::Result<u32> {
    u32::try_from(len).map_err(|_| io::Error::other(format!("{len} bytes do not fit a frame")))
}

fn write_frame(out: &mut impl Write, bytes: &[u8]) -> io::Result<()> {
    out.write_all(&frame_len(bytes.len())?.to_le_bytes())?;
    out.write_all(bytes)
}

fn read_exact(
    input: &mut impl Read,
    buf: &mut [u8],
    what: &'static str,
) -> Result<(), BackupFileError> {
    input.read_exact(buf).map_err(|e| match e.kind() {
        io::ErrorKind::UnexpectedEof => BackupFileError::Truncated(what),
        _ => e.into(),
    })
}

fn read_u32(input: &mut impl Read, what: &'static str) -> Result<u32, BackupFileError> {
    let mut bytes = [0; 4];
    read_exact(input, &mut bytes, what)?;
    Ok(u32::from_le_bytes(bytes))
}

fn read_u64(input: &mut impl Read, what: &'static str) -> Result<u64, BackupFileError> {
    let mut bytes = [0; 8];
    read_exact(input, &mut bytes, what)?;
    Ok(u64::from_le_bytes(bytes))
}

fn read_frame(input: &mut impl Read, what: &'static str) -> Result<Vec<u8>, BackupFileError> {
    let len = read_u32(input, what)?;
    // `take` grows the buffer as bytes arrive, whatever the length claims.
    let mut bytes = Vec::new();
    input.take(u64::from(len)).read_to_end(&mut bytes)?;
    if bytes.len() != len as usize {
        return Err(BackupFileError::Truncated(what));
    }
    Ok(bytes)
}

/// Hashes every byte that passes through, and counts them.
struct Hashing<T> {
    inner: T,
    hasher: Sha256,
    bytes: u64,
}

impl<T> Hashing<T> {
    fn new(inner: T) -> Self {
        Hashing {
            inner,
            hasher: Sha256::new(),
            bytes: 0,
        }
    }
}

impl<T: Write> Write for Hashing<T> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl<T: Read> Read for Hashing<T> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Snapshot<Vec<u8>> {
        Snapshot {
            layout_version: 3,
            trees: vec![Tree {
                name: b"__sled__default".to_vec(),
                records: vec![(b"a".to_vec(), b"1".to_vec()), (b"b".to_vec(), vec![])],
            }],
        }
    }

    fn encoded() -> Vec<u8> {
        let mut bytes = Vec::new();
        write(&sample(), &mut bytes).unwrap();
        bytes
    }

    #[test]
    fn a_backup_reads_back_record_for_record() {
        let bytes = encoded();
        let summary = verify(&mut &bytes[..]).unwrap();
        assert_eq!((summary.records, summary.bytes), (2, bytes.len() as u64));
        let (read, _) = read(&mut &bytes[..]).unwrap();
        assert_eq!(read.layout_version, 3);
        assert_eq!(read.trees[0].name, sample().trees[0].name);
        assert_eq!(read.trees[0].records, sample().trees[0].records);
    }

    #[test]
    fn every_truncation_and_every_flipped_byte_is_refused() {
        let bytes = encoded();
        for len in 0..bytes.len() {
            assert!(read(&mut &bytes[..len]).is_err(), "truncated to {len}");
        }
        for i in 0..bytes.len() {
            let mut flipped = bytes.clone();
            flipped[i] ^= 0x40;
            assert!(read(&mut &flipped[..]).is_err(), "byte {i} flipped");
        }
        let mut longer = bytes;
        longer.push(0);
        assert!(matches!(
            read(&mut &longer[..]),
            Err(BackupFileError::Corrupt(_))
        ));
    }
}
