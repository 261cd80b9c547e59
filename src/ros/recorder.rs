//! The recorder node (`ipiv record`): subscribes to every topic of the node set and writes a
//! rosbag2 bag (see [`BagWriter`]): log time = when the sample arrived, publish time = the
//! writer's source timestamp (the header stamp when DDS gives none). Ctrl-C or SIGTERM
//! finishes the bag; a SIGKILL leaves everything up to the last flush (≤ 1 s old) readable.

use std::path::PathBuf;
use std::pin::pin;
use std::time::Duration;

use futures::StreamExt;
use ros2_client::{MessageInfo, ROSTime, ReadResult};

use crate::bag::cdr;
use crate::bag::writer::{BagSummary, BagWriter, FLUSH_EVERY};
use crate::error::Result;
use crate::ros::context::{node, DdsOptions};
use crate::ros::runtime;
use crate::wire::msgs::{CartPoleState, Command, Diagnostics, Header};
use crate::wire::topics;

/// The recorder's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordConfig {
    pub dds: DdsOptions,
    /// The bag directory to create.
    pub out: PathBuf,
    pub zstd: bool,
    /// Stop after this long (None: until stopped).
    pub duration: Option<Duration>,
}

fn ns(t: ROSTime) -> u64 {
    u64::try_from(t.to_nanos()).unwrap_or(0)
}

fn header_ns(h: &Header) -> u64 {
    u64::try_from(runtime::stamp_ns(h)).unwrap_or(0)
}

/// Records until stopped; returns what the bag holds.
pub fn run(cfg: &RecordConfig) -> Result<BagSummary> {
    let stop_rx = runtime::stop_signal()?;
    let mut bag = BagWriter::create(&cfg.out, cfg.zstd)?;
    for t in topics::ALL {
        bag.add_topic(t.name, t.type_name)?;
    }
    let ctx = cfg.dds.context()?;
    let mut node = node(&ctx, "recorder", ros2_client::NodeOptions::new())?;
    let states = runtime::observer::<CartPoleState>(&ctx, &mut node, topics::STATE)?;
    let observations = runtime::observer::<CartPoleState>(&ctx, &mut node, topics::OBSERVATION)?;
    let commands = runtime::observer::<Command>(&ctx, &mut node, topics::COMMAND)?;
    let diagnostics = runtime::observer::<Diagnostics>(&ctx, &mut node, topics::DIAGNOSTICS)?;
    runtime::spawn_spinner(&mut node)?;

    enum Event {
        Sample(&'static str, Result<(Vec<u8>, u64)>),
        Undecodable(&'static str, String),
        Flush,
        Stop,
    }
    fn sample<M: serde::Serialize>(
        topic: &'static str,
        r: ReadResult<(M, MessageInfo)>,
        stamp: impl Fn(&M) -> u64,
    ) -> Event {
        match r {
            Ok((m, info)) => {
                let publish = info.source_timestamp().map(ns).unwrap_or_else(|| stamp(&m));
                Event::Sample(topic, cdr::encode(&m).map(|b| (b, publish)))
            }
            Err(e) => Event::Undecodable(topic, format!("{e:?}")),
        }
    }
    let s = states.async_stream().map(|r| {
        sample(topics::STATE.name, r, |m: &CartPoleState| {
            header_ns(&m.header)
        })
    });
    let o = observations.async_stream().map(|r| {
        sample(topics::OBSERVATION.name, r, |m: &CartPoleState| {
            header_ns(&m.header)
        })
    });
    let c = commands
        .async_stream()
        .map(|r| sample(topics::COMMAND.name, r, |m: &Command| header_ns(&m.header)));
    let d = diagnostics.async_stream().map(|r| {
        sample(topics::DIAGNOSTICS.name, r, |m: &Diagnostics| {
            header_ns(&m.header)
        })
    });
    let mut events = pin!(futures::stream::select(
        futures::stream::select(s, o),
        futures::stream::select(
            futures::stream::select(c, d),
            futures::stream::select(
                runtime::ticker(FLUSH_EVERY).map(|_| Event::Flush),
                stop_rx.map(|_| Event::Stop)
            )
        )
    ));
    let deadline = cfg.duration.map(|d| std::time::Instant::now() + d);
    let result: Result<()> = futures::executor::block_on(async {
        while let Some(ev) = events.next().await {
            match ev {
                Event::Stop => break,
                Event::Flush => {
                    bag.flush()?;
                    if deadline.is_some_and(|d| std::time::Instant::now() >= d) {
                        break;
                    }
                }
                Event::Undecodable(topic, e) => tracing::warn!("{topic}: undecodable sample: {e}"),
                Event::Sample(topic, Ok((bytes, publish))) => {
                    bag.write(topic, ns(node.time_now_not_simulated()), publish, &bytes)?;
                }
                Event::Sample(topic, Err(e)) => tracing::error!("{topic}: {e}"),
            }
        }
        Ok(())
    });
    result?;
    bag.finish()
}
