//! MCAP recordings: read back by Python (`mcap` + `mcap-ros2-support`, and `rosbags`), replayed to the
//! same reports bit for bit, robust to SIGKILL (readable up to the last flushed chunk) and finished
//! on SIGTERM; corrupt files are errors, never panics.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use vla_corrector_core::LagDims;
use vla_corrector_ros::cdr;
use vla_corrector_ros::config::{DetectorSettings, NodeConfig, Preset, Record, Topics};
use vla_corrector_ros::engine::{Engine, Model};
use vla_corrector_ros::mcap_io::{Kind, Recorder, read_recording, read_recording_bytes, recover};
use vla_corrector_ros::msg::{ExecutedAction, Header, LatentFrame, StepReport, Time};
use vla_corrector_ros::replay::{ModelSpec, ReplayOptions, RunSettings, replay};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vla-corrector-ros"))
}

fn simulate(path: &Path, extra: &[&str]) {
    let out = bin().arg("simulate").arg("--record").arg(path).args(extra).output().unwrap();
    assert!(out.status.success(), "simulate failed: {}", String::from_utf8_lossy(&out.stderr));
}

fn report_bytes(path: &Path) -> Vec<Vec<u8>> {
    let rec = read_recording(path).unwrap();
    rec.messages.iter().filter(|m| m.kind == Kind::Report).map(|m| m.data.clone()).collect()
}

#[test]
fn a_simulated_recording_replays_to_the_same_reports_and_python_reads_it() {
    let dir = common::temp_dir("sim");
    let path = dir.join("sim.mcap");
    simulate(&path, &["--steps", "300", "--disturb", "150:170"]);
    let rec = read_recording(&path).unwrap();
    assert_eq!(rec.truncated, None);
    let count = |k| rec.messages.iter().filter(|m| m.kind == k).count();
    assert_eq!((count(Kind::Latent), count(Kind::Action), count(Kind::Report)), (300, 300, 300));
    assert!(count(Kind::Interrupt) >= 1, "the disturbance fires no Interrupt");
    let (reports, bad) = rec.decoded::<StepReport>(Kind::Report);
    assert_eq!(bad, 0);
    assert!(reports.iter().any(|r| r.event == StepReport::EVENT_INTERRUPT && (150..175).contains(&r.step)));

    // Replay with the recorded settings: the same bytes; its output replays the same again.
    let out1 = dir.join("replay1.mcap");
    let o = replay(&path, &ReplayOptions { output: Some(out1.clone()), ..ReplayOptions::default() }).unwrap();
    assert!(o.identical, "replay differs from the recording");
    assert_eq!(o.reports.len(), 300);
    assert_eq!(report_bytes(&out1), report_bytes(&path));
    let o2 = replay(&out1, &ReplayOptions::default()).unwrap();
    assert!(o2.identical);

    // Other settings: the paper preset and a changed patience give other reports, same steps.
    let other = DetectorSettings { preset: Preset::Paper, patience: Some(2), ..DetectorSettings::default() };
    let out2 = dir.join("replay_paper.mcap");
    let o3 =
        replay(&path, &ReplayOptions { detector: Some(other), output: Some(out2.clone()), ..ReplayOptions::default() })
            .unwrap();
    assert_eq!(o3.reports.len(), 300);
    assert!(!o3.identical);
    assert_eq!(o3.settings.detector.resolve().patience, 2);
    assert_eq!(RunSettings::from_info(&read_recording(&out2).unwrap().info).unwrap().detector.resolve().patience, 2);

    // The CLI says so too.
    let cli = bin().arg("replay").arg(&path).output().unwrap();
    assert!(cli.status.success());
    assert!(String::from_utf8_lossy(&cli.stdout).contains("identical to the recorded reports: yes"));
    let cli = bin().args(["replay", "--preset", "paper", "--set", "window=10"]).arg(&path).output().unwrap();
    assert!(cli.status.success(), "{}", String::from_utf8_lossy(&cli.stderr));

    let Some(python) = common::python() else { return };
    for file in [&path, &out1, &out2] {
        let v = common::mcap_check(&python, file, false);
        assert_eq!(v["profile"], "ros2");
        assert_eq!(v["compression"], serde_json::json!(["zstd"]));
        assert!(v["chunks"].as_u64().unwrap() >= 1);
        let topics = &v["topics"];
        assert_eq!(topics["/vla_corrector/latents"]["count"], 300);
        assert_eq!(topics["/vla_corrector/actions"]["count"], 300);
        assert_eq!(topics["/vla_corrector/reports"]["count"], 300);
        assert_eq!(topics["/vla_corrector/reports"]["type"], "vla_corrector_msgs/msg/StepReport");
        let total: u64 = topics.as_object().unwrap().values().map(|t| t["count"].as_u64().unwrap()).sum();
        assert_eq!(v["statistics_messages"].as_u64().unwrap(), total);
        assert_eq!(v["decoded_by_mcap_ros2"].as_u64().unwrap(), total);
        assert!(v["metadata"]["vla_corrector"]["settings"].as_str().unwrap().contains("detector"));
    }
    // Python's view of the reports equals Rust's.
    let v = common::mcap_check(&python, &path, false);
    let py: Vec<(u64, u64)> = v["reports"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["step"].as_u64().unwrap(), r["score_bits"].as_u64().unwrap()))
        .collect();
    let rs: Vec<(u64, u64)> = reports.iter().map(|r| (r.step, r.score.to_bits())).collect();
    assert_eq!(py, rs);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recording made in-process with a trained corrector (the a7 fixture: D 16, A 7, k 10) and every
/// kind of bad input, replayed to the same reports and counters.
#[test]
fn a_corrector_recording_with_bad_inputs_replays_exactly() {
    let dir = common::temp_dir("corrector");
    let path = dir.join("a7.mcap");
    let corrector = common::crate_dir().join("../fixtures/golden/corrector/a7");
    let settings = RunSettings {
        k: 10,
        tokens: 3,
        dim: 16,
        action: 7,
        detector: DetectorSettings::explicit(&DetectorSettings::default().resolve()),
        model: ModelSpec::Corrector(corrector.clone()),
        corrector_sha256: None,
        max_pending: 8,
        max_ahead: Some(10.0),
    };
    let mut engine = settings.engine(settings.load_model().unwrap()).unwrap();
    let info = settings.to_info(&[]).unwrap();
    let mut rec = Recorder::create(&path, &Topics::default(), &Record::default(), &info).unwrap();
    let mut rng = 12345u64;
    let mut next = move || {
        rng = rng.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        ((rng >> 40) as f32 / (1u64 << 24) as f32) - 0.5
    };
    let mut z = vec![0.0f32; 48];
    let stamp = |t: i64| Time::from_nanos(1_000_000_000 + t * 20_000_000).unwrap();
    let feed = |engine: &mut Engine, rec: &mut Recorder<_>, l: Option<LatentFrame>, a: Option<ExecutedAction>| {
        for (kind, out) in [
            l.map(|l| {
                rec.write(Kind::Latent, 1, &l).unwrap();
                (Kind::Latent, engine.on_latent(l))
            }),
            a.map(|a| {
                rec.write(Kind::Action, 2, &a).unwrap();
                (Kind::Action, engine.on_action(a))
            }),
        ]
        .into_iter()
        .flatten()
        {
            let _ = kind;
            if let Ok(Some(out)) = out {
                rec.write(Kind::Report, 3, &out.report).unwrap();
                if let Some(i) = &out.interrupt {
                    rec.write(Kind::Interrupt, 3, i).unwrap();
                }
            }
        }
    };
    for t in 0..200i64 {
        let header = Header { stamp: stamp(t), frame_id: "cam".into() };
        let a: Vec<f32> = (0..7).map(|_| next()).collect();
        let latent = LatentFrame { header: header.clone(), tokens: 3, dim: 16, data: z.clone() };
        let action = ExecutedAction { header: header.clone(), data: a.clone() };
        match t % 23 {
            // The action first.
            3 => feed(&mut engine, &mut rec, None, Some(action.clone())),
            // The latent twice (a duplicate while pending), then the pair.
            5 => feed(&mut engine, &mut rec, Some(latent.clone()), None),
            // NaN latent: dropped, its action ends unpaired.
            7 => feed(
                &mut engine,
                &mut rec,
                Some(LatentFrame { data: vec![f32::NAN; 48], ..latent.clone() }),
                Some(action.clone()),
            ),
            // Wrong size.
            11 => feed(
                &mut engine,
                &mut rec,
                Some(LatentFrame { tokens: 2, data: vec![0.0; 32], ..latent.clone() }),
                None,
            ),
            // A stamp going backwards.
            13 if t > 20 => feed(
                &mut engine,
                &mut rec,
                None,
                Some(ExecutedAction { header: Header { stamp: stamp(t - 5), ..header.clone() }, data: a.clone() }),
            ),
            // Missing action.
            17 => feed(&mut engine, &mut rec, Some(latent.clone()), None),
            _ => {}
        }
        match t % 23 {
            3 => feed(&mut engine, &mut rec, Some(latent), None),
            5 => feed(&mut engine, &mut rec, Some(latent), Some(action)),
            7 | 17 => {}
            _ => feed(&mut engine, &mut rec, Some(latent), Some(action)),
        }
        let drift = if (120..140).contains(&t) { -1.0 } else { 1.0 };
        for (i, v) in z.iter_mut().enumerate() {
            *v += drift * 0.3 * a[i % 7] + 0.05 * next();
        }
    }
    let live = *engine.counters();
    rec.finish().unwrap();
    assert!(live.duplicate >= 8 && live.invalid >= 16 && live.late >= 7 && live.unpaired_latents >= 8, "{live}");
    assert!(live.unpaired_actions >= 8, "{live}");
    let o = replay(&path, &ReplayOptions::default()).unwrap();
    assert!(o.identical);
    assert_eq!(o.counters, live);
    assert_eq!(o.reports.len() as u64, live.steps);
    assert!(o.reports.iter().any(|r| r.score_status == StepReport::SCORE_DEFINED));
    assert!(o.reports.iter().take(10).all(|r| r.score_status == StepReport::SCORE_BEFORE_LAG && r.score.is_nan()));
    if let Some(python) = common::python() {
        let v = common::mcap_check(&python, &path, false);
        assert_eq!(v["topics"]["/vla_corrector/reports"]["count"].as_u64().unwrap(), live.steps);
    }
    // An engine whose corrector does not fit the dimensions is refused.
    let dims = LagDims::new(10, 3, 8, 7).unwrap();
    assert!(
        Engine::new(dims, DetectorSettings::default().resolve(), Model::load_corrector(&corrector, 3).unwrap(), 8)
            .is_err()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn spawn_simulate(path: &Path) -> Child {
    bin()
        .args(["simulate", "--steps", "0", "--rate", "400", "--flush-ms", "100", "--record"])
        .arg(path)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

fn wait_for_messages(path: &Path, at_least: usize) {
    let end = Instant::now() + Duration::from_secs(20);
    while Instant::now() < end {
        if let Ok(bytes) = std::fs::read(path)
            && let Ok(rec) = read_recording_bytes(&bytes)
            && rec.messages.len() >= at_least
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("the recording never reached {at_least} messages");
}

#[test]
fn after_sigkill_the_recording_is_readable_up_to_the_last_flushed_chunk() {
    let dir = common::temp_dir("kill");
    let path: PathBuf = dir.join("killed.mcap");
    let mut child = spawn_simulate(&path);
    wait_for_messages(&path, 600);
    std::thread::sleep(Duration::from_millis(250));
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    assert!(!status.success());
    let rec = read_recording(&path).unwrap();
    assert!(rec.truncated.is_some(), "a killed recording has no data end");
    assert!(rec.messages.len() >= 600, "{} messages", rec.messages.len());
    for kind in [Kind::Latent, Kind::Action, Kind::Report] {
        let n = rec.messages.iter().filter(|m| m.kind == kind).count();
        assert!(n >= 150, "{kind:?}: {n}");
    }
    let sequences: Vec<u32> = rec.messages.iter().map(|m| m.sequence).collect();
    assert!(sequences.windows(2).all(|w| w[1] == w[0] + 1), "a gap inside the flushed chunks");
    let (reports, bad) = rec.decoded::<StepReport>(Kind::Report);
    assert_eq!(bad, 0);
    // A replay of what survived gives the recorded reports (the inputs after the last report left
    // out).
    let o = replay(&path, &ReplayOptions::default()).unwrap();
    assert!(o.identical);
    assert_eq!(o.reports.len(), reports.len());
    for (a, b) in o.reports.iter().zip(&reports) {
        assert_eq!(cdr::encode(a).unwrap(), cdr::encode(b).unwrap());
    }
    if let Some(python) = common::python() {
        let v = common::mcap_check(&python, &path, true);
        let total: usize =
            v["topics"].as_object().unwrap().values().map(|t| t["count"].as_u64().unwrap() as usize).sum();
        assert_eq!(total, rec.messages.len(), "Python reads as many messages as Rust");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The byte offsets just after each chunk record of a finished recording.
fn chunk_ends(bytes: &[u8]) -> Vec<usize> {
    let mut ends = Vec::new();
    let mut at = 8; // the magic
    while at + 9 <= bytes.len() {
        let op = bytes[at];
        let len = usize::try_from(u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap())).unwrap();
        at += 9 + len;
        match op {
            0x06 => ends.push(at),
            0x0f => break, // data end
            _ => {}
        }
    }
    ends
}

#[test]
fn a_recording_cut_anywhere_replays_its_reported_steps_and_recovers_into_a_file_python_seeks() {
    let dir = common::temp_dir("cut");
    let full = dir.join("full.mcap");
    simulate(&full, &["--steps", "150", "--disturb", "60:80", "--chunk-size", "1024"]);
    let bytes = std::fs::read(&full).unwrap();
    let ends = chunk_ends(&bytes);
    assert!(ends.len() >= 20, "{} chunks", ends.len());
    // The first chunk holds the schemas and channels, the settings record follows it. Every chunk
    // end after that but the last (the file would be whole), and 20 offsets anywhere after the
    // second chunk (a fixed linear congruential sequence).
    let mut cuts: Vec<usize> = ends[1..ends.len() - 1].to_vec();
    let mut x: u64 = 12_345;
    for _ in 0..20 {
        x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        cuts.push(ends[1] + usize::try_from(x >> 33).unwrap() % (ends[ends.len() - 1] - ends[1]));
    }
    let (mut after_inputs, mut cut_files, mut recovered_files) = (0, Vec::new(), Vec::new());
    for (i, &cut) in cuts.iter().enumerate() {
        let path = dir.join(format!("cut{i}.mcap"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let rec = read_recording(&path).unwrap();
        assert!(rec.truncated.is_some(), "cut at {cut}");
        let last_report = rec.messages.iter().rposition(|m| m.kind == Kind::Report).unwrap_or(0);
        let inputs_after =
            rec.messages[last_report..].iter().filter(|m| matches!(m.kind, Kind::Latent | Kind::Action)).count();
        // The command line where a chunk closed between a step's action and its report, and on
        // every 8th cut; the library elsewhere (the same code).
        let after_action = rec.messages.last().is_some_and(|m| m.kind == Kind::Action);
        after_inputs += usize::from(after_action);
        let cli = after_action || i % 8 == 0;
        // The replay compares the steps whose report was recorded, and says what it left out.
        let o = replay(&path, &ReplayOptions::default()).unwrap();
        assert!(o.identical, "cut at {cut}: the replay differs from the recording");
        assert_eq!((o.reports.len(), o.dropped_inputs), (o.recorded_reports, inputs_after), "cut at {cut}");
        let out = dir.join(format!("recovered{i}.mcap"));
        if cli {
            let run = bin().arg("replay").arg(&path).output().unwrap();
            let text = String::from_utf8_lossy(&run.stdout);
            assert!(run.status.success(), "cut at {cut}: {text}{}", String::from_utf8_lossy(&run.stderr));
            assert!(text.contains(&format!("{inputs_after} inputs after it were not replayed")), "{text}");
            // recover: a finished file with every message of the complete chunks, which replays the
            // same.
            let r = bin().arg("recover").arg(&path).arg("-o").arg(&out).output().unwrap();
            assert!(r.status.success(), "recover: {}", String::from_utf8_lossy(&r.stderr));
        } else {
            recover(&path, &out).unwrap();
        }
        let back = read_recording(&out).unwrap();
        assert_eq!(back.truncated, None, "cut at {cut}: the recovered file is not finished");
        assert_eq!(back.messages, rec.messages, "cut at {cut}");
        assert_eq!(back.info.get("settings"), rec.info.get("settings"));
        let o2 = replay(&out, &ReplayOptions::default()).unwrap();
        assert!(
            o2.identical && o2.dropped_inputs == inputs_after,
            "cut at {cut}: the recovered file replays otherwise"
        );
        cut_files.push((path, rec.messages.iter().map(|m| m.sequence).collect::<Vec<u32>>()));
        recovered_files.push(out);
    }
    assert!(after_inputs >= 1, "no chunk closed between an action and its report: the case is not tested");
    eprintln!("{} cuts, {after_inputs} of them after a step's inputs and before its report", cuts.len());

    // The official Python reader: its seeking make_reader fails on every cut file and opens every
    // recovered one, with the messages of the complete chunks, each decoded by mcap-ros2-support.
    let Some(python) = common::python() else { return };
    let files: Vec<&Path> =
        cut_files.iter().map(|(p, _)| p.as_path()).chain(recovered_files.iter().map(PathBuf::as_path)).collect();
    let out = Command::new(&python)
        .arg(common::crate_dir().join("tests/mcap_check.py"))
        .arg("--seek")
        .args(&files)
        .output()
        .unwrap();
    assert!(out.status.success(), "mcap_check.py --seek: {}", String::from_utf8_lossy(&out.stderr));
    let seen: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let (cut_seen, recovered_seen) = seen.split_at(cut_files.len());
    for ((path, _), v) in cut_files.iter().zip(cut_seen) {
        assert!(!v["error"].is_null(), "{}: make_reader opened a cut file: {v}", path.display());
    }
    for (((path, sequences), v), file) in cut_files.iter().zip(recovered_seen).zip(&recovered_files) {
        assert!(v["error"].is_null(), "{} recovered from {}: {v}", file.display(), path.display());
        let got: Vec<u32> =
            v["sequences"].as_array().unwrap().iter().map(|s| u32::try_from(s.as_u64().unwrap()).unwrap()).collect();
        assert_eq!(&got, sequences, "{}", file.display());
        assert_eq!(v["statistics_messages"].as_u64().unwrap() as usize, sequences.len());
        assert_eq!(v["decoded"].as_u64().unwrap() as usize, sequences.len());
        assert_eq!(v["profile"], "ros2");
        assert!(v["metadata"]["vla_corrector"]["settings"].as_str().unwrap().contains("detector"));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_settings_name_the_corrector_by_its_path_as_given_and_its_content() {
    // The path as given (relative here: the tests run in host-ros/), not made absolute.
    let given = PathBuf::from("../fixtures/golden/corrector/tiny");
    let config = NodeConfig { corrector: Some(given.clone()), tokens: 4, ..NodeConfig::default() };
    let (settings, _) = RunSettings::from_node(&config).unwrap();
    assert_eq!(settings.model, ModelSpec::Corrector(given.clone()));
    let yaml = settings.to_info(&[]).unwrap().remove("settings").unwrap();
    assert!(yaml.contains("model: !corrector ../fixtures/golden/corrector/tiny\n"), "{yaml}");
    // Each file's SHA-256, as coreutils' sha256sum computes it.
    let hashes = settings.corrector_sha256.clone().expect("no corrector hashes");
    for file in ["config.json", "model.safetensors"] {
        let out = Command::new("sha256sum").arg(given.join(file)).output().unwrap();
        let hex = String::from_utf8(out.stdout).unwrap().split_whitespace().next().unwrap().to_string();
        assert_eq!(hashes.get(file), Some(&hex), "{file}");
        assert!(yaml.contains(&hex), "{yaml}");
    }
    assert_eq!(hashes.len(), 2);

    // A recording made with a copy of it replays; once the copy's weights change, the replay with
    // the recorded settings refuses, naming the file.
    let dir = common::temp_dir("hash");
    let copy = dir.join("corrector");
    std::fs::create_dir_all(&copy).unwrap();
    for file in ["config.json", "model.safetensors"] {
        std::fs::copy(given.join(file), copy.join(file)).unwrap();
    }
    let (settings, _) =
        RunSettings::from_node(&NodeConfig { corrector: Some(copy.clone()), tokens: 4, ..NodeConfig::default() })
            .unwrap();
    let path = dir.join("made.mcap");
    Recorder::create(&path, &Topics::default(), &Record::default(), &settings.to_info(&[]).unwrap())
        .unwrap()
        .finish()
        .unwrap();
    assert!(replay(&path, &ReplayOptions::default()).unwrap().identical);
    let mut weights = std::fs::read(copy.join("model.safetensors")).unwrap();
    let last = weights.len() - 1;
    weights[last] ^= 1;
    std::fs::write(copy.join("model.safetensors"), weights).unwrap();
    let e = replay(&path, &ReplayOptions::default()).unwrap_err().to_string();
    assert!(e.contains("model.safetensors") && e.contains("sha256"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigterm_and_sigint_finish_the_recording() {
    for signal in ["-TERM", "-INT"] {
        let dir = common::temp_dir(&format!("term{signal}"));
        let path = dir.join("stopped.mcap");
        let mut child = spawn_simulate(&path);
        wait_for_messages(&path, 300);
        let kill = Command::new("kill").arg(signal).arg(child.id().to_string()).status().unwrap();
        assert!(kill.success());
        let status = child.wait().unwrap();
        assert!(status.success(), "{signal}: exit {status}");
        let rec = read_recording(&path).unwrap();
        assert_eq!(rec.truncated, None, "{signal}: the recording is not finished");
        assert!(replay(&path, &ReplayOptions::default()).unwrap().identical);
        if let Some(python) = common::python() {
            let v = common::mcap_check(&python, &path, false);
            assert_eq!(v["statistics_messages"].as_u64().unwrap() as usize, rec.messages.len());
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn corrupt_files_are_errors_or_truncations_never_panics() {
    let dir = common::temp_dir("corrupt");
    let path = dir.join("ok.mcap");
    simulate(&path, &["--steps", "60"]);
    let bytes = std::fs::read(&path).unwrap();
    assert!(read_recording_bytes(b"not an mcap file").is_err());
    assert!(read_recording_bytes(&[]).is_err());
    let full = read_recording_bytes(&bytes).unwrap().messages.len();
    for cut in (0..bytes.len()).step_by(97) {
        if let Ok(r) = read_recording_bytes(&bytes[..cut]) {
            assert!(r.messages.len() <= full);
        }
    }
    let mut x = 99u64;
    for _ in 0..200 {
        let mut b = bytes.clone();
        for _ in 0..4 {
            x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            let i = (x >> 33) as usize % b.len();
            b[i] ^= (x >> 20) as u8 | 1;
        }
        if let Ok(r) = read_recording_bytes(&b) {
            // Replaying whatever decodes must not panic either.
            let _ = vla_corrector_ros::replay::replay_recording(&r, &ReplayOptions::default());
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A missing or foreign input file is named in the error, and the CLI does not repeat "settings:".
#[test]
fn a_bad_input_file_is_named() {
    let dir = common::temp_dir("bad-input");
    let missing = dir.join("missing.mcap");
    let err = replay(&missing, &ReplayOptions::default()).unwrap_err().to_string();
    assert!(err.contains(&format!("cannot read {}: ", missing.display())), "{err}");
    let foreign = dir.join("foreign.mcap");
    std::fs::write(&foreign, b"not an mcap file").unwrap();
    let err = replay(&foreign, &ReplayOptions::default()).unwrap_err().to_string();
    assert!(err.contains(&format!("{}: the file does not start with the MCAP magic", foreign.display())), "{err}");
    let out = bin().arg("replay").arg(&missing).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains(&missing.display().to_string()), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The node's settings errors say "settings:" once (a `ReplayError` names its part itself).
#[test]
fn a_settings_error_of_the_node_says_settings_once() {
    let config = vla_corrector_ros::config::NodeConfig::default();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let err = vla_corrector_ros::node::run(&config, &stop).unwrap_err().to_string();
    assert!(err.contains("settings: ") && !err.contains("settings: settings:"), "{err}");
}
