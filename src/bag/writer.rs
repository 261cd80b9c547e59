//! The bag writer: a rosbag2 bag directory `<dir>/metadata.yaml` + `<dir>/<name>_0.mcap`
//! (profile `ros2`, `ros2msg` schemas, `cdr` channels with their offered QoS, chunked with
//! message indexes and statistics). It ends a chunk and flushes it to the file at least every
//! [`FLUSH_EVERY`], so a killed recorder loses at most that much; `finish` writes the bag
//! metadata (the MCAP `rosbag2` record, as Jazzy does), the summary, and metadata.yaml.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::bag::metadata::{self, TopicEntry};
use crate::bag::schema;
use crate::error::{Error, Result};

/// The longest a written message waits in memory before it is on disk.
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// What a finished bag holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BagSummary {
    pub dir: PathBuf,
    pub file: PathBuf,
    pub topics: Vec<TopicEntry>,
    pub start_ns: u64,
    pub end_ns: u64,
}

/// Writes one bag.
pub struct BagWriter {
    dir: PathBuf,
    file: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    /// topic → (channel id, type name, count), in the order topics were added.
    channels: HashMap<String, (u16, String, u64)>,
    order: Vec<String>,
    sequence: u32,
    bounds: Option<(u64, u64)>,
    last_flush: Instant,
}

fn mcap_err(path: &Path, e: mcap::McapError) -> Error {
    Error::bag(path, format!("MCAP: {e}"))
}

impl BagWriter {
    /// Creates the bag directory `dir` (it must not exist yet); `zstd` compresses chunks.
    pub fn create(dir: &Path, zstd: bool) -> Result<Self> {
        if dir.exists() {
            return Err(Error::bag(
                dir,
                "already exists (a bag directory must be new)",
            ));
        }
        let name = dir
            .file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| Error::bag(dir, "has no usable name"))?
            .to_string();
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let file = dir.join(format!("{name}_0.mcap"));
        let f = File::create(&file).map_err(|e| Error::io(&file, e))?;
        let mcap = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("ipiv ", env!("CARGO_PKG_VERSION")))
            .compression(zstd.then_some(mcap::Compression::Zstd))
            .chunk_size(Some(1 << 20))
            .create(BufWriter::new(f))
            .map_err(|e| mcap_err(&file, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            file,
            mcap,
            channels: HashMap::new(),
            order: Vec::new(),
            sequence: 0,
            bounds: None,
            last_flush: Instant::now(),
        })
    }

    /// Declares `topic` of type `type_name` (one of [`schema::known`]).
    pub fn add_topic(&mut self, topic: &str, type_name: &str) -> Result<()> {
        let text = schema::of(type_name)
            .ok_or_else(|| Error::invalid(topic, format!("unknown message type {type_name}")))?;
        let schema_id = self
            .mcap
            .add_schema(type_name, schema::ENCODING, text.as_bytes())
            .map_err(|e| mcap_err(&self.file, e))?;
        let meta = BTreeMap::from([
            (
                "offered_qos_profiles".to_string(),
                metadata::offered_qos_profiles(topic),
            ),
            ("topic_type_hash".to_string(), String::new()),
        ]);
        let id = self
            .mcap
            .add_channel(schema_id, topic, "cdr", &meta)
            .map_err(|e| mcap_err(&self.file, e))?;
        self.channels
            .insert(topic.to_string(), (id, type_name.to_string(), 0));
        self.order.push(topic.to_string());
        Ok(())
    }

    /// Writes one CDR payload received at `log_time` (ns since the epoch) and sent at
    /// `publish_time`.
    pub fn write(
        &mut self,
        topic: &str,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<()> {
        let Some((id, _, count)) = self.channels.get_mut(topic) else {
            return Err(Error::invalid(topic, "not declared with add_topic"));
        };
        *count += 1;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: *id,
            sequence: self.sequence,
            log_time,
            publish_time,
        };
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|e| mcap_err(&self.file, e))?;
        self.bounds = Some(match self.bounds {
            None => (log_time, log_time),
            Some((a, b)) => (a.min(log_time), b.max(log_time)),
        });
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    /// Ends the current chunk and pushes it to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.last_flush = Instant::now();
        self.mcap.flush().map_err(|e| mcap_err(&self.file, e))
    }

    /// Writes the bag metadata record, the summary and metadata.yaml.
    pub fn finish(mut self) -> Result<BagSummary> {
        let topics: Vec<TopicEntry> = self
            .order
            .iter()
            .map(|t| {
                let (_, ty, n) = &self.channels[t];
                TopicEntry {
                    name: t.clone(),
                    type_name: ty.clone(),
                    count: *n,
                }
            })
            .collect();
        let (start_ns, end_ns) = self.bounds.unwrap_or((0, 0));
        let file_name = self
            .file
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        let record = mcap::records::Metadata {
            name: metadata::MCAP_RECORD.to_string(),
            metadata: BTreeMap::from([(
                metadata::MCAP_RECORD_KEY.to_string(),
                metadata::bag_metadata(&file_name, start_ns, end_ns, &topics),
            )]),
        };
        self.mcap
            .write_metadata(&record)
            .map_err(|e| mcap_err(&self.file, e))?;
        self.mcap.finish().map_err(|e| mcap_err(&self.file, e))?;
        let yaml = metadata::render(&file_name, start_ns, end_ns, &topics);
        crate::agent::checkpoint::write_atomic(&self.dir.join("metadata.yaml"), &yaml)?;
        Ok(BagSummary {
            dir: self.dir.clone(),
            file: self.file.clone(),
            topics,
            start_ns,
            end_ns,
        })
    }
}
