//! Where the service keeps files: uploaded recordings, each job's finished stages (one archive
//! per stage, so that another worker can resume) and its artefacts. A local directory by
//! default; any store the `object_store` crate speaks (S3 and its kin) for many machines.
//!
//! Every object is written whole or not at all (the store's put and multipart upload are
//! atomic: a local store writes to a staging file and renames), so a reader never sees half a
//! file. Keys are made here from our own identifiers and SHA-256s, never from a request value.

use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use bytes::Bytes;
use futures_util::StreamExt;
use futures_util::stream::BoxStream;
use object_store::path::Path as Key;
use object_store::{ObjectStore, ObjectStoreExt, WriteMultipart};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Whether `e` comes, at bottom, from a disk (or quota) with no room left: the one failure a
/// client should hear about as such (HTTP 507, a job's "out of disk space"), not as a bug.
pub fn is_storage_full(e: &anyhow::Error) -> bool {
    let full = |io: &std::io::Error| {
        matches!(
            io.kind(),
            std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
        )
    };
    let image_full =
        |i: &image::ImageError| matches!(i, image::ImageError::IoError(io) if full(io));
    // The episode format's errors hold their I/O cause as a field, not as a source (and the
    // importers' errors wrap them transparently), so the chain alone does not reach it.
    let data_full = |data: &watchlearn_data::DataError| match data {
        watchlearn_data::DataError::Io { cause, .. } => full(cause),
        watchlearn_data::DataError::Image { cause, .. } => image_full(cause),
        _ => false,
    };
    e.chain().any(|cause| {
        if let Some(data) = cause.downcast_ref::<watchlearn_data::DataError>() {
            return data_full(data);
        }
        if let Some(watchlearn_interop::InteropError::Data(data)) = cause.downcast_ref() {
            return data_full(data);
        }
        cause.downcast_ref::<std::io::Error>().is_some_and(full)
            || cause
                .downcast_ref::<image::ImageError>()
                .is_some_and(image_full)
    })
}

/// Multipart part size: S3's minimum is 5 MiB; 8 MiB keeps memory per upload small.
const PART_BYTES: usize = 8 << 20;

/// The file store.
#[derive(Debug, Clone)]
pub struct Store {
    inner: Arc<dyn ObjectStore>,
    prefix: String,
    url: String,
}

impl Store {
    /// Opens the store at `url`: a directory (`file:///abs/dir` or a plain path; created if
    /// missing) or `s3://bucket/prefix` (endpoint and credentials from the `AWS_*`
    /// environment variables: `AWS_ENDPOINT`, `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`,
    /// `AWS_REGION`, `AWS_ALLOW_HTTP=true` for a plain-HTTP endpoint).
    pub fn open(url: &str) -> anyhow::Result<Self> {
        if let Some(rest) = url.strip_prefix("s3://") {
            return open_s3(url, rest);
        }
        let dir = url.strip_prefix("file://").unwrap_or(url);
        anyhow::ensure!(
            !dir.contains("://"),
            "store {url}: not a directory, file:///DIR or s3://BUCKET/PREFIX"
        );
        std::fs::create_dir_all(dir)
            .with_context(|| format!("store {url}: cannot create {dir}"))?;
        let local = object_store::local::LocalFileSystem::new_with_prefix(dir)
            .with_context(|| format!("store {url}: cannot open {dir}"))?;
        Ok(Self {
            inner: Arc::new(local),
            prefix: String::new(),
            url: url.to_string(),
        })
    }

    /// What the store is, for logs.
    pub fn url(&self) -> &str {
        &self.url
    }

    fn key(&self, key: &str) -> Key {
        Key::from(format!("{}{key}", self.prefix))
    }

    /// Uploads `file` to `key`, streamed in parts (never whole in memory).
    pub async fn put_file(&self, key: &str, file: &Path) -> anyhow::Result<u64> {
        let location = self.key(key);
        let mut input = tokio::fs::File::open(file)
            .await
            .with_context(|| format!("cannot open {}", file.display()))?;
        let upload = self
            .inner
            .put_multipart(&location)
            .await
            .with_context(|| format!("store {}: cannot start {key}", self.url))?;
        let mut writer = WriteMultipart::new_with_chunk_size(upload, PART_BYTES);
        let mut buf = vec![0u8; 1 << 20];
        let mut total = 0u64;
        loop {
            let n = match input.read(&mut buf).await {
                Ok(n) => n,
                Err(e) => {
                    let _ = writer.abort().await;
                    return Err(e).with_context(|| format!("cannot read {}", file.display()));
                }
            };
            if n == 0 {
                break;
            }
            if let Err(e) = writer.wait_for_capacity(2).await {
                let _ = writer.abort().await;
                return Err(e).with_context(|| format!("store {}: writing {key}", self.url));
            }
            writer.write(&buf[..n]);
            total += n as u64;
        }
        writer
            .finish()
            .await
            .with_context(|| format!("store {}: writing {key}", self.url))?;
        Ok(total)
    }

    /// Downloads `key` into `file` (written beside it and renamed when whole).
    pub async fn get_to_file(&self, key: &str, file: &Path) -> anyhow::Result<u64> {
        let mut stream = self.get_stream(key).await?;
        let partial = file.with_extension("partial-download");
        let mut out = tokio::fs::File::create(&partial)
            .await
            .with_context(|| format!("cannot create {}", partial.display()))?;
        let mut total = 0u64;
        while let Some(chunk) = stream.next().await {
            let chunk = chunk.with_context(|| format!("store {}: reading {key}", self.url))?;
            out.write_all(&chunk)
                .await
                .with_context(|| format!("cannot write {}", partial.display()))?;
            total += chunk.len() as u64;
        }
        out.sync_all().await?;
        drop(out);
        tokio::fs::rename(&partial, file).await.with_context(|| {
            format!("cannot rename {} to {}", partial.display(), file.display())
        })?;
        Ok(total)
    }

    /// The bytes of `key`, as a stream.
    pub async fn get_stream(
        &self,
        key: &str,
    ) -> anyhow::Result<BoxStream<'static, object_store::Result<Bytes>>> {
        let got = self
            .inner
            .get(&self.key(key))
            .await
            .with_context(|| format!("store {}: cannot read {key}", self.url))?;
        Ok(got.into_stream())
    }

    /// Whether `key` exists.
    pub async fn exists(&self, key: &str) -> anyhow::Result<bool> {
        match self.inner.head(&self.key(key)).await {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(e).with_context(|| format!("store {}: cannot look up {key}", self.url)),
        }
    }
}

#[cfg(feature = "s3")]
fn open_s3(url: &str, rest: &str) -> anyhow::Result<Store> {
    let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
    anyhow::ensure!(!bucket.is_empty(), "store {url}: no bucket");
    let s3 = object_store::aws::AmazonS3Builder::from_env()
        .with_bucket_name(bucket)
        .build()
        .with_context(|| format!("store {url}"))?;
    let prefix = prefix.trim_matches('/');
    Ok(Store {
        inner: Arc::new(s3),
        prefix: if prefix.is_empty() {
            String::new()
        } else {
            format!("{prefix}/")
        },
        url: url.to_string(),
    })
}

#[cfg(not(feature = "s3"))]
fn open_s3(url: &str, _rest: &str) -> anyhow::Result<Store> {
    anyhow::bail!("store {url}: this build has no S3 support (build with the `s3` feature)")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_file_goes_in_and_comes_back_the_same() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
        let src = dir.path().join("in.bin");
        // More than one part, not a multiple of the part size.
        let bytes: Vec<u8> = (0..(PART_BYTES + 12_345))
            .map(|i| (i % 251) as u8)
            .collect();
        std::fs::write(&src, &bytes).unwrap();
        assert!(!store.exists("a/b.bin").await.unwrap());
        assert_eq!(
            store.put_file("a/b.bin", &src).await.unwrap(),
            bytes.len() as u64
        );
        assert!(store.exists("a/b.bin").await.unwrap());
        let back = dir.path().join("back.bin");
        store.get_to_file("a/b.bin", &back).await.unwrap();
        assert_eq!(std::fs::read(&back).unwrap(), bytes);
        assert!(store.get_stream("a/missing").await.is_err());
    }

    #[test]
    fn a_full_disk_is_told_from_other_failures_through_any_context() {
        use std::io::Write;
        // Linux's /dev/full answers every write with ENOSPC.
        let mut full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let e = anyhow::Error::from(
            full.write_all(b"x")
                .and_then(|()| full.flush())
                .unwrap_err(),
        )
        .context("cannot write x")
        .context("store: writing y");
        assert!(is_storage_full(&e), "{e:#}");
        // The same, met while writing an episode (its error keeps the cause as a field).
        let mut full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let data = watchlearn_data::DataError::Io {
            path: "demos/episode_0000/frames.jsonl".into(),
            cause: full
                .write_all(b"x")
                .and_then(|()| full.flush())
                .unwrap_err(),
        };
        assert!(is_storage_full(
            &anyhow::Error::from(data).context("import")
        ));
        let missing = std::fs::read("/nonexistent/file").unwrap_err();
        assert!(!is_storage_full(
            &anyhow::Error::from(missing).context("cannot read")
        ));
    }
}
