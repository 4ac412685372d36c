//! `vla-corrector-ros`: the monitor node, replay of recordings, and tools around them.
#![forbid(unsafe_code)]

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use tracing::{error, info};
use vla_corrector_ros::config::{DetectorSettings, NodeConfig, Preset, Record};
use vla_corrector_ros::engine::Model;
use vla_corrector_ros::mcap_io::{Kind, Recorder, now_ns, recover};
use vla_corrector_ros::msg::{ExecutedAction, LatentFrame, PACKAGE, RosMessage, StepReport};
use vla_corrector_ros::replay::{ModelSpec, ReplayOptions, RunSettings, replay};
use vla_corrector_ros::sim::SimWorld;
use vla_corrector_ros::{cdr, node};

#[derive(Parser)]
#[command(version, about = "VLA-Corrector's monitor as a ROS 2 node, MCAP recording and replay")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the node: subscribe to latents and executed actions, publish reports and interrupts.
    Run {
        /// Parameters file (YAML; a ROS 2 `ros__parameters` file works too).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Override one parameter, e.g. `--set detector.window=20` (repeatable; values are YAML).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Record every input and output to this MCAP file (same as `--set record.path=...`).
        #[arg(long)]
        record: Option<PathBuf>,
        /// On exit, write the counters and what is still pending to this file as JSON.
        #[arg(long)]
        stats: Option<PathBuf>,
    },
    /// Feed a recording through the monitor offline and write a new recording with the reports.
    Replay {
        /// The recording.
        input: PathBuf,
        /// The new recording (inputs + replayed reports and interrupts).
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Another detector preset (the recorded settings otherwise).
        #[arg(long)]
        preset: Option<String>,
        /// Detector overrides on top of `--preset` (or of `reference_eval`), e.g. `--set window=20`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Another corrector folder.
        #[arg(long)]
        corrector: Option<PathBuf>,
    },
    /// Write the messages of a cut recording's complete chunks into a finished MCAP file (summary,
    /// indexes, footer), as `mcap recover` does, so that seeking readers (Foxglove, Python `mcap`'s
    /// `make_reader`) open it.
    Recover {
        /// The recording (cut short by a killed node, or finished: then it is copied).
        input: PathBuf,
        /// The finished file to write.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// A simulated episode through the monitor without DDS, recorded to MCAP (a demo, and a source
    /// of recordings).
    Simulate {
        /// The recording.
        #[arg(long)]
        record: PathBuf,
        /// Steps (0 = until stopped).
        #[arg(long, default_value_t = 200)]
        steps: u64,
        /// Steps per second (0 = as fast as possible).
        #[arg(long, default_value_t = 0.0)]
        rate: f64,
        /// L, D, A.
        #[arg(long, default_value_t = 4)]
        tokens: u32,
        /// D.
        #[arg(long, default_value_t = 8)]
        dim: u32,
        /// A.
        #[arg(long, default_value_t = 3)]
        action: usize,
        /// Disturbance `START:END` (steps).
        #[arg(long, default_value = "120:140")]
        disturb: String,
        /// Seed.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Flush interval of the recording (ms).
        #[arg(long, default_value_t = 500)]
        flush_ms: u64,
        /// Uncompressed bytes after which a chunk is closed (at least 1024).
        #[arg(long, default_value_t = 1 << 20)]
        chunk_size: u64,
    },
    /// Publish a simulated episode's latents and actions over DDS (a test peer).
    SimPublish {
        /// Steps.
        #[arg(long, default_value_t = 200)]
        steps: u64,
        /// Steps per second.
        #[arg(long, default_value_t = 50.0)]
        rate: f64,
        /// L.
        #[arg(long, default_value_t = 4)]
        tokens: u32,
        /// D.
        #[arg(long, default_value_t = 8)]
        dim: u32,
        /// A.
        #[arg(long, default_value_t = 3)]
        action: usize,
        /// Seed.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Wait this long for the node to match before publishing (s).
        #[arg(long, default_value_t = 2.0)]
        wait: f64,
    },
    /// Print reports as JSON lines, one per message (a test peer, like `ros2 topic echo`).
    Echo {
        /// Stop after this many reports.
        #[arg(long, default_value_t = 0)]
        count: u64,
        /// Stop after this many seconds.
        #[arg(long, default_value_t = 30.0)]
        timeout: f64,
        /// The reports topic.
        #[arg(long, default_value = "/vla_corrector/reports")]
        topic: String,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse().command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("{e}");
            ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> Result<(), String> {
    match command {
        Command::Run { params, set, record, stats } => {
            let text = match &params {
                Some(p) => std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?,
                None => String::new(),
            };
            let mut config = NodeConfig::from_yaml(&text, &set).map_err(|e| e.to_string())?;
            if record.is_some() {
                config.record.path = record;
            }
            let stop = node::stop_flag().map_err(|e| e.to_string())?;
            let summary = node::run(&config, &stop).map_err(|e| e.to_string())?;
            info!(counters = %summary.counters, "node finished");
            if let Some(path) = stats {
                let json = serde_json::to_string(&summary).map_err(|e| e.to_string())?;
                std::fs::write(&path, json + "\n").map_err(|e| format!("{}: {e}", path.display()))?;
            }
            Ok(())
        }
        Command::Replay { input, output, preset, set, corrector } => {
            let detector = if preset.is_some() || !set.is_empty() {
                let mut yaml = String::new();
                if let Some(p) = &preset {
                    yaml.push_str(&format!("preset: {p}\n"));
                }
                let overrides: Vec<String> = set.iter().map(|s| format!("detector.{s}")).collect();
                let wrapped = NodeConfig::from_yaml(
                    &format!("detector:\n{}", if yaml.is_empty() { "  {}\n".to_string() } else { format!("  {yaml}") }),
                    &overrides,
                )
                .map_err(|e| e.to_string())?;
                Some(wrapped.detector)
            } else {
                None
            };
            let options = ReplayOptions { detector, model: corrector.map(ModelSpec::Corrector), output };
            let out = replay(&input, &options).map_err(|e| e.to_string())?;
            let interrupts: Vec<u64> = out.interrupts.iter().map(|i| i.step).collect();
            println!(
                "replayed {} reports ({} recorded), interrupts at steps {interrupts:?}",
                out.reports.len(),
                out.recorded_reports
            );
            println!("counters: {}", out.counters);
            if let Some(t) = &out.truncated {
                println!("the recording ends early: {t}");
            }
            if out.truncated.is_some() || out.dropped_inputs > 0 {
                println!(
                    "replayed the inputs up to its last report; {} inputs after it were not replayed",
                    out.dropped_inputs
                );
            }
            let same_settings = options.detector.is_none() && options.model.is_none();
            if same_settings {
                println!("identical to the recorded reports: {}", if out.identical { "yes" } else { "NO" });
                if !out.identical {
                    return Err("replay with the recorded settings differs from the recording".into());
                }
            }
            Ok(())
        }
        Command::Recover { input, output } => {
            let r = recover(&input, &output).map_err(|e| e.to_string())?;
            println!("recovered {} messages into {}", r.messages, output.display());
            match &r.truncated {
                Some(t) => {
                    println!("{} ends early ({t}): what followed its last complete chunk is lost", input.display())
                }
                None => println!("{} was finished: copied", input.display()),
            }
            Ok(())
        }
        Command::Simulate { record, steps, rate, tokens, dim, action, disturb, seed, flush_ms, chunk_size } => {
            let (a, b) = disturb.split_once(':').ok_or("--disturb: expected START:END")?;
            let range = a.parse::<u64>().map_err(|e| format!("--disturb: {e}"))?
                ..b.parse::<u64>().map_err(|e| format!("--disturb: {e}"))?;
            let gain = 0.5;
            let settings = RunSettings {
                k: 1,
                tokens: tokens as usize,
                dim: dim as usize,
                action,
                detector: DetectorSettings::explicit(
                    &DetectorSettings { preset: Preset::ReferenceEval, ..DetectorSettings::default() }.resolve(),
                ),
                model: ModelSpec::ActionTiled(gain),
                corrector_sha256: None,
                max_pending: 64,
                max_ahead: Some(10.0),
            };
            let mut engine = settings.engine(Model::ActionTiled { gain }).map_err(|e| e.to_string())?;
            let info =
                settings.to_info(&[("source", "vla-corrector-ros simulate".into())]).map_err(|e| e.to_string())?;
            let options = Record { path: Some(record.clone()), flush_ms, chunk_size };
            let mut rec = Recorder::create(&record, &Default::default(), &options, &info).map_err(|e| e.to_string())?;
            let stop = node::stop_flag().map_err(|e| e.to_string())?;
            let mut world = SimWorld::new(tokens, dim, action, gain, range, seed);
            let start = Instant::now();
            let mut t = 0u64;
            while (steps == 0 || t < steps) && !stop.load(Ordering::Relaxed) {
                if rate > 0.0 {
                    let due = start + Duration::from_secs_f64(t as f64 / rate);
                    while Instant::now() < due && !stop.load(Ordering::Relaxed) {
                        std::thread::sleep((due - Instant::now()).min(Duration::from_millis(10)));
                        rec.tick().map_err(|e| e.to_string())?;
                    }
                }
                let (latent, act) = world.step();
                rec.write(Kind::Latent, now_ns(), &latent).map_err(|e| e.to_string())?;
                let _ = engine.on_latent(latent);
                rec.write(Kind::Action, now_ns(), &act).map_err(|e| e.to_string())?;
                if let Ok(Some(out)) = engine.on_action(act) {
                    rec.write(Kind::Report, now_ns(), &out.report).map_err(|e| e.to_string())?;
                    if let Some(i) = &out.interrupt {
                        rec.write(Kind::Interrupt, now_ns(), i).map_err(|e| e.to_string())?;
                    }
                }
                t += 1;
            }
            let n = rec.messages();
            rec.finish().map_err(|e| e.to_string())?;
            println!("simulated {t} steps, {n} messages in {}: {}", record.display(), engine.counters());
            Ok(())
        }
        Command::SimPublish { steps, rate, tokens, dim, action, seed, wait } => {
            sim_publish(steps, rate, tokens, dim, action, seed, wait)
        }
        Command::Echo { count, timeout, topic } => echo(count, timeout, &topic),
    }
}

fn dds_node(name: &str) -> Result<ros2_client::dds::Node, String> {
    let context = ros2_client::Context::new().map_err(|e| format!("DDS: {e:?}"))?;
    context
        .new_node(
            ros2_client::NodeName::new("/", name).map_err(|e| format!("{e:?}"))?,
            ros2_client::NodeOptions::new().enable_rosout(false),
        )
        .map_err(|e| format!("node: {e:?}"))
}

fn sim_publish(
    steps: u64,
    rate: f64,
    tokens: u32,
    dim: u32,
    action: usize,
    seed: u64,
    wait: f64,
) -> Result<(), String> {
    use vla_corrector_ros::config::Reliability;
    let mut node = dds_node("vla_corrector_sim")?;
    let q = node::qos(Reliability::Reliable, 64);
    let lt = node
        .create_topic(
            &node::topic_name("/vla_corrector/latents").map_err(|e| e.to_string())?,
            ros2_client::MessageTypeName::new(PACKAGE, LatentFrame::NAME),
            &q,
        )
        .map_err(|e| format!("{e:?}"))?;
    let at = node
        .create_topic(
            &node::topic_name("/vla_corrector/actions").map_err(|e| e.to_string())?,
            ros2_client::MessageTypeName::new(PACKAGE, ExecutedAction::NAME),
            &q,
        )
        .map_err(|e| format!("{e:?}"))?;
    let lp = node.create_publisher::<LatentFrame>(&lt, None).map_err(|e| format!("{e:?}"))?;
    let ap = node.create_publisher::<ExecutedAction>(&at, None).map_err(|e| format!("{e:?}"))?;
    std::thread::sleep(Duration::from_secs_f64(wait));
    let mut world = SimWorld::new(tokens, dim, action, 0.5, 120..140, seed);
    let start = Instant::now();
    for t in 0..steps {
        let due = start + Duration::from_secs_f64(t as f64 / rate.max(0.001));
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        let (l, a) = world.step();
        lp.publish(l).map_err(|e| format!("publish: {e:?}"))?;
        ap.publish(a).map_err(|e| format!("publish: {e:?}"))?;
    }
    // Let reliable writers deliver the tail.
    std::thread::sleep(Duration::from_secs(1));
    eprintln!("published {steps} steps");
    Ok(())
}

fn echo(count: u64, timeout: f64, topic: &str) -> Result<(), String> {
    use vla_corrector_ros::config::Reliability;
    let mut node = dds_node("vla_corrector_echo")?;
    let q = node::qos(Reliability::Reliable, 64);
    let t = node
        .create_topic(
            &node::topic_name(topic).map_err(|e| e.to_string())?,
            ros2_client::MessageTypeName::new(PACKAGE, StepReport::NAME),
            &q,
        )
        .map_err(|e| format!("{e:?}"))?;
    let sub = node.create_subscription::<StepReport>(&t, None).map_err(|e| format!("{e:?}"))?;
    let end = Instant::now() + Duration::from_secs_f64(timeout);
    let mut n = 0;
    while Instant::now() < end && (count == 0 || n < count) {
        match sub.take() {
            Ok(Some((r, _))) => {
                n += 1;
                let hex: String =
                    cdr::encode(&r).map_err(|e| e.to_string())?.iter().map(|b| format!("{b:02x}")).collect();
                println!(
                    "{{\"step\":{},\"event\":{},\"state\":{},\"score_bits\":{},\"cdr\":\"{hex}\"}}",
                    r.step,
                    r.event,
                    r.state,
                    r.score.to_bits()
                );
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => eprintln!("undecodable report: {e:?}"),
        }
    }
    eprintln!("received {n} reports");
    Ok(())
}
