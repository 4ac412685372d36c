//! MCAP recording and reading.
//!
//! A recording is what `ros2 bag record -s mcap` writes and what Foxglove, Python `mcap` +
//! `mcap-ros2-support` and `rosbags` read: profile `ros2`, one `ros2msg` schema per message type
//! (the `.msg` text, then each dependency after a line of 80 `=` and `MSG: pkg/Name`), channels
//! with message encoding `cdr`, messages as CDR with the encapsulation header, zstd-compressed
//! chunks, and a metadata record `vla_corrector` with the settings of the run.
//!
//! Flush policy: a chunk is closed and written when it holds [`Record::chunk_size`] bytes, and at the
//! latest [`Record::flush_ms`] after its first message ([`Recorder::tick`]), each time followed by a
//! flush of the file, so that after a `SIGKILL` the file is readable up to the last closed chunk
//! ([`read_recording`] reads such a file and says where it stopped). [`Recorder::finish`] writes the
//! summary and footer.
//!
//! A file cut short has no summary, indexes or footer, which seeking readers (Python `mcap`'s
//! `make_reader`, Foxglove) need; [`recover`] (`vla-corrector-ros recover`, what `mcap recover`
//! does) writes the messages of its complete chunks, with the channels and the settings, into a
//! finished file. What a kill loses is the open chunk: at most the messages of the last
//! `flush_ms`, and fewer than `chunk_size` bytes.
//!
//! Every message carries `log_time` (when it was received or produced, ns since the epoch),
//! `publish_time` (its header stamp in ns, 0 if negative) and one sequence number across all
//! channels, in the order the node handled the messages: the order a replay feeds them in.

use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::cdr::{self, CdrError};
use crate::config::{Record, Topics};
use crate::msg::{EpisodeReset, ExecutedAction, Header, InterruptEvent, LatentFrame, RosMessage, StepReport};

/// The name of the metadata record holding the run's settings.
pub const METADATA_NAME: &str = "vla_corrector";

/// Why recording or reading failed.
#[derive(Debug)]
pub enum McapIoError {
    /// File I/O.
    Io(std::io::Error),
    /// The MCAP library.
    Mcap(mcap::McapError),
    /// A message did not encode.
    Cdr(CdrError),
    /// The file is not a recording of this node (no channel of a known type, ...).
    Format(String),
}

impl fmt::Display for McapIoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io(e) => write!(f, "MCAP I/O: {e}"),
            Self::Mcap(e) => write!(f, "MCAP: {e}"),
            Self::Cdr(e) => e.fmt(f),
            Self::Format(e) => write!(f, "MCAP: {e}"),
        }
    }
}

impl std::error::Error for McapIoError {}

impl From<std::io::Error> for McapIoError {
    fn from(e: std::io::Error) -> Self {
        Self::Io(e)
    }
}

impl From<mcap::McapError> for McapIoError {
    fn from(e: mcap::McapError) -> Self {
        Self::Mcap(e)
    }
}

impl From<CdrError> for McapIoError {
    fn from(e: CdrError) -> Self {
        Self::Cdr(e)
    }
}

/// The five kinds of message a recording holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Kind {
    /// `LatentFrame` (input).
    Latent,
    /// `ExecutedAction` (input).
    Action,
    /// `StepReport` (output).
    Report,
    /// `InterruptEvent` (output).
    Interrupt,
    /// `EpisodeReset` (input).
    Reset,
}

impl Kind {
    /// Every kind.
    pub const ALL: [Self; 5] = [Self::Latent, Self::Action, Self::Report, Self::Interrupt, Self::Reset];

    /// The ROS 2 type name.
    #[must_use]
    pub fn type_name(self) -> String {
        match self {
            Self::Latent => LatentFrame::type_name(),
            Self::Action => ExecutedAction::type_name(),
            Self::Report => StepReport::type_name(),
            Self::Interrupt => InterruptEvent::type_name(),
            Self::Reset => EpisodeReset::type_name(),
        }
    }

    fn schema(self) -> String {
        match self {
            Self::Latent => LatentFrame::ros2msg_schema(),
            Self::Action => ExecutedAction::ros2msg_schema(),
            Self::Report => StepReport::ros2msg_schema(),
            Self::Interrupt => InterruptEvent::ros2msg_schema(),
            Self::Reset => EpisodeReset::ros2msg_schema(),
        }
    }

    fn topic(self, topics: &Topics) -> &str {
        match self {
            Self::Latent => &topics.latents,
            Self::Action => &topics.actions,
            Self::Report => &topics.reports,
            Self::Interrupt => &topics.interrupts,
            Self::Reset => &topics.reset,
        }
    }

    fn topic_mut(self, topics: &mut Topics) -> &mut String {
        match self {
            Self::Latent => &mut topics.latents,
            Self::Action => &mut topics.actions,
            Self::Report => &mut topics.reports,
            Self::Interrupt => &mut topics.interrupts,
            Self::Reset => &mut topics.reset,
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Nanoseconds since the Unix epoch, now.
#[must_use]
pub fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// A header's stamp in ns for `publish_time` (0 when negative or invalid).
fn stamp_ns(h: &Header) -> u64 {
    h.stamp.as_nanos().and_then(|n| u64::try_from(n).ok()).unwrap_or(0)
}

/// Writes a recording.
pub struct Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: [u16; 5],
    sequence: u32,
    flush_every: Duration,
    unflushed_since: Option<Instant>,
    messages: u64,
}

impl<W: Write + Seek> fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Recorder").field("messages", &self.messages).finish_non_exhaustive()
    }
}

impl Recorder<BufWriter<File>> {
    /// Creates (truncates) `path` and starts a recording there.
    ///
    /// # Errors
    /// The file cannot be created, or the first records cannot be written.
    pub fn create(
        path: &Path,
        topics: &Topics,
        options: &Record,
        info: &BTreeMap<String, String>,
    ) -> Result<Self, McapIoError> {
        let file = File::create(path)?;
        Self::new(BufWriter::with_capacity(1 << 16, file), topics, options, info)
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// Starts a recording on `w`: header, the five schemas and channels, the settings `info` as the
    /// metadata record [`METADATA_NAME`], flushed at once so that even an empty recording opens.
    ///
    /// # Errors
    /// A write failed.
    pub fn new(w: W, topics: &Topics, options: &Record, info: &BTreeMap<String, String>) -> Result<Self, McapIoError> {
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("vla-corrector-ros ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(options.chunk_size.max(1024)))
            .create(w)?;
        let mut channels = [0u16; 5];
        for kind in Kind::ALL {
            let schema = writer.add_schema(&kind.type_name(), "ros2msg", kind.schema().as_bytes())?;
            let mut meta = BTreeMap::new();
            meta.insert("offered_qos_profiles".to_string(), String::new());
            channels[kind.index()] = writer.add_channel(schema, kind.topic(topics), "cdr", &meta)?;
        }
        writer.write_metadata(&mcap::records::Metadata { name: METADATA_NAME.into(), metadata: info.clone() })?;
        writer.flush()?;
        Ok(Self {
            writer,
            channels,
            sequence: 0,
            flush_every: Duration::from_millis(options.flush_ms.max(1)),
            unflushed_since: None,
            messages: 0,
        })
    }

    /// Messages written so far.
    #[must_use]
    pub const fn messages(&self) -> u64 {
        self.messages
    }

    /// Records `message` of `kind` received or produced at `log_time` (ns).
    ///
    /// # Errors
    /// The message does not encode, or a write failed.
    pub fn write<M: RosMessage + HasHeader>(
        &mut self,
        kind: Kind,
        log_time: u64,
        message: &M,
    ) -> Result<(), McapIoError> {
        let bytes = cdr::encode(message)?;
        self.write_raw(kind, log_time, stamp_ns(message.header()), &bytes)
    }

    /// Records a message read from another recording as it was: its kind, times, sequence number
    /// and bytes.
    ///
    /// # Errors
    /// A write failed.
    pub fn write_recorded(&mut self, m: &Recorded) -> Result<(), McapIoError> {
        self.sequence = m.sequence;
        self.write_raw(m.kind, m.log_time, m.publish_time, &m.data)
    }

    /// Records CDR bytes as they are (encapsulation header included).
    ///
    /// # Errors
    /// A write failed.
    pub fn write_raw(&mut self, kind: Kind, log_time: u64, publish_time: u64, cdr: &[u8]) -> Result<(), McapIoError> {
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[kind.index()],
            sequence: self.sequence,
            log_time,
            publish_time,
        };
        self.writer.write_to_known_channel(&header, cdr)?;
        self.sequence = self.sequence.wrapping_add(1);
        self.messages += 1;
        if self.unflushed_since.is_none() {
            self.unflushed_since = Some(Instant::now());
        }
        self.tick()
    }

    /// Closes the open chunk and flushes the file if its first message waited `flush_ms`; call it
    /// when idle too.
    ///
    /// # Errors
    /// A write failed.
    pub fn tick(&mut self) -> Result<(), McapIoError> {
        if self.unflushed_since.is_some_and(|t| t.elapsed() >= self.flush_every) {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the open chunk and flushes the file now.
    ///
    /// # Errors
    /// A write failed.
    pub fn flush(&mut self) -> Result<(), McapIoError> {
        self.writer.flush()?;
        self.unflushed_since = None;
        Ok(())
    }

    /// Writes the last chunk, the summary and the footer, and returns the underlying writer.
    ///
    /// # Errors
    /// A write failed.
    pub fn finish(mut self) -> Result<W, McapIoError> {
        self.writer.finish()?;
        let mut w = self.writer.into_inner();
        w.flush()?;
        Ok(w)
    }
}

/// Messages with a `std_msgs/Header`.
pub trait HasHeader {
    /// The header.
    fn header(&self) -> &Header;
}

macro_rules! has_header {
    ($($t:ty),*) => { $( impl HasHeader for $t { fn header(&self) -> &Header { &self.header } } )* };
}
has_header!(LatentFrame, ExecutedAction, StepReport, InterruptEvent, EpisodeReset);

/// One recorded message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Recorded {
    /// Its kind (from the channel's schema name).
    pub kind: Kind,
    /// The channel's topic.
    pub topic: String,
    /// The sequence number.
    pub sequence: u32,
    /// When it was received or produced (ns).
    pub log_time: u64,
    /// Its stamp (ns).
    pub publish_time: u64,
    /// CDR bytes.
    pub data: Vec<u8>,
}

/// A recording read back.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// The `vla_corrector` metadata (empty if absent).
    pub info: BTreeMap<String, String>,
    /// The topic of each kind's channel (the defaults for kinds without one).
    pub topics: Topics,
    /// Every message of a known kind, in file order.
    pub messages: Vec<Recorded>,
    /// Messages on channels of other types, skipped.
    pub skipped: u64,
    /// `Some(reason)` when the file ends early (a killed recorder): everything before it is here.
    pub truncated: Option<String>,
}

impl Recording {
    /// The messages of one kind, decoded; undecodable ones are counted in the second value.
    #[must_use]
    pub fn decoded<M: RosMessage>(&self, kind: Kind) -> (Vec<M>, u64) {
        let mut out = Vec::new();
        let mut bad = 0;
        for m in self.messages.iter().filter(|m| m.kind == kind) {
            match cdr::decode::<M>(&m.data) {
                Ok(v) => out.push(v),
                Err(_) => bad += 1,
            }
        }
        (out, bad)
    }
}

/// Reads a recording, a truncated one too (up to its last complete chunk).
///
/// # Errors
/// The file cannot be read, or does not start like an MCAP file.
pub fn read_recording(path: &Path) -> Result<Recording, McapIoError> {
    let shown = path.display();
    let bytes = std::fs::read(path)
        .map_err(|e| McapIoError::Io(std::io::Error::new(e.kind(), format!("cannot read {shown}: {e}"))))?;
    read_recording_bytes(&bytes).map_err(|e| match e {
        McapIoError::Format(why) => McapIoError::Format(format!("{shown}: {why}")),
        McapIoError::Mcap(why) => McapIoError::Format(format!("{shown}: {why}")),
        other => other,
    })
}

/// [`read_recording`] on bytes in memory.
///
/// # Errors
/// The bytes do not start like an MCAP file.
pub fn read_recording_bytes(bytes: &[u8]) -> Result<Recording, McapIoError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(McapIoError::Format("the file does not start with the MCAP magic".into()));
    }
    let mut rec = Recording::default();
    let (end, damage) = valid_prefix(bytes);
    let bytes = &bytes[..end];
    let mut schemas: BTreeMap<u16, Option<Kind>> = BTreeMap::new();
    let mut channels: BTreeMap<u16, (Option<Kind>, String)> = BTreeMap::new();
    let limit =
        usize::try_from(MAX_CHUNK_BYTES).unwrap_or(usize::MAX).min(bytes.len().saturating_mul(64).max(16 << 20));
    let mut reader = mcap::sans_io::LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    let mut input = bytes;
    let mut ended = false;
    while let Some(event) = reader.next_event() {
        let record = match event {
            Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(input.len());
                reader.insert(n).copy_from_slice(&input[..n]);
                reader.notify_read(n);
                input = &input[n..];
                continue;
            }
            Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data }) => mcap::parse_record(opcode, data),
            Err(e) => Err(e),
        };
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                rec.truncated = Some(e.to_string());
                break;
            }
        };
        match record {
            mcap::records::Record::Schema { header, .. } => {
                let kind = Kind::ALL.into_iter().find(|k| k.type_name() == header.name);
                schemas.insert(header.id, kind);
            }
            mcap::records::Record::Channel(c) => {
                let kind = schemas.get(&c.schema_id).copied().flatten().filter(|_| c.message_encoding == "cdr");
                if let Some(k) = kind {
                    k.topic_mut(&mut rec.topics).clone_from(&c.topic);
                }
                channels.insert(c.id, (kind, c.topic));
            }
            mcap::records::Record::Message { header, data } => match channels.get(&header.channel_id) {
                Some((Some(kind), topic)) => rec.messages.push(Recorded {
                    kind: *kind,
                    topic: topic.clone(),
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                }),
                _ => rec.skipped += 1,
            },
            mcap::records::Record::Metadata(m) if m.name == METADATA_NAME => rec.info = m.metadata,
            mcap::records::Record::DataEnd(_) => {
                ended = true;
                break;
            }
            _ => {}
        }
    }
    if !ended && rec.truncated.is_none() {
        rec.truncated = Some(damage.unwrap_or_else(|| "the file ends before the data end record".into()));
    }
    Ok(rec)
}

/// The largest uncompressed chunk accepted (the recorder writes about [`Record::chunk_size`]).
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// The length of the longest prefix of whole, plausible top-level records (the magic included), and
/// what is wrong after it. The `mcap` crate trusts a chunk's `uncompressed_size` and allocates it
/// before checking anything, so a damaged size would abort the process: such chunks, and anything
/// after them, are cut off here.
fn valid_prefix(bytes: &[u8]) -> (usize, Option<String>) {
    let magic = mcap::MAGIC.len();
    let mut at = magic;
    loop {
        let Some(head) = bytes.get(at..at + 9) else {
            return (at, (at != bytes.len()).then(|| format!("a partial record at byte {at}")));
        };
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or([0xff; 8]));
        let body_start = at + 9;
        let Some(body) = usize::try_from(len).ok().and_then(|l| bytes.get(body_start..body_start.checked_add(l)?))
        else {
            return (at, Some(format!("record 0x{op:02x} at byte {at} runs past the end of the file")));
        };
        if op == 0x06 {
            // Chunk: start, end, uncompressed_size, uncompressed_crc, compression, records.
            let size = body.get(16..24).map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0xff; 8])));
            match size {
                Some(n) if n <= MAX_CHUNK_BYTES => {}
                _ => return (at, Some(format!("chunk at byte {at} claims an implausible uncompressed size"))),
            }
        }
        if op == 0x02 {
            // Footer: nothing of interest follows.
            return (bytes.len(), None);
        }
        at = body_start + body.len();
    }
}

/// The metadata key [`recover`] adds to the settings record of a file it recovered: where and why
/// the input ended. A replay treats such a file as cut short ([`crate::replay`]).
pub const RECOVERED_KEY: &str = "recovered_from_truncation";

/// What [`recover`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Recovered {
    /// Messages written (every message of the input's complete chunks).
    pub messages: usize,
    /// Where and why the input ended early; `None` for a finished input (copied as it was).
    pub truncated: Option<String>,
}

/// Writes the messages of `input`'s complete chunks, its channels and its settings into a finished
/// recording at `output` (summary, chunk and message indexes, statistics, footer): a file cut short
/// by a killed node becomes one that seeking readers open. Sequence numbers, times and bytes are
/// kept; the chunks are the recorder's (zstd, [`Record::chunk_size`] by default).
///
/// # Errors
/// `input` cannot be read or is not an MCAP file, `output` cannot be written.
pub fn recover(input: &Path, output: &Path) -> Result<Recovered, McapIoError> {
    let rec = read_recording(input)?;
    let mut info = rec.info.clone();
    if let Some(why) = &rec.truncated {
        info.insert(RECOVERED_KEY.into(), why.clone());
    }
    let mut out = Recorder::create(output, &rec.topics, &Record::default(), &info)?;
    for m in &rec.messages {
        out.write_recorded(m)?;
    }
    out.finish()?;
    Ok(Recovered { messages: rec.messages.len(), truncated: rec.truncated })
}
