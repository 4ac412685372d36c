//! `piper-emulator`: the emulated AgileX PiPER on python-can's `udp_multicast` wire format.
//!
//! Refuses to run unless the network namespace holds nothing but `lo` (multicast must never leave
//! the machine; `--any-network` overrides). Scheduled faults take a time in seconds after start.
//!
//! ```text
//! piper-emulator [--group 239.74.163.2] [--port 43113] [--feedback-hz 200] [--tau-ms 50]
//!                [--initial d1,d2,d3,d4,d5,d6] [--duration S] [--drop-every N] [--delay-ms MS]
//!                [--refuse-mode] [--errors BITS@S] [--status CODE@S] [--silent-at S] [--stall J@S]
//!                [--push J:DEG@S] [--bus-off-at S] [--driver-status J:BITS@S] [--low-speed-hz 40]
//!                [--no-end-pose] [--any-network] [--quiet]
//! ```

#![forbid(unsafe_code)]

use std::process::ExitCode;
use std::time::{Duration, Instant};

use vla_corrector_can::emulator::{ArmEmulator, EmulatorConfig};
use vla_corrector_can::protocol::{ArmErrors, ArmStatusCode, DriverStatus};
use vla_corrector_can::transport::udp_multicast::{UdpMulticastBus, UdpMulticastConfig};
use vla_corrector_can::transport::{ControllerState, ErrorFrame};

#[derive(Clone, Copy, Debug)]
enum Scheduled {
    Errors(u16),
    Status(u8),
    Silent,
    Stall(usize),
    Push(usize, f64),
    BusOff,
    DriverStatus(usize, u8),
}

struct Args {
    bus: UdpMulticastConfig,
    emu: EmulatorConfig,
    duration: Option<f64>,
    drop_every: u32,
    delay: Duration,
    refuse_mode: bool,
    schedule: Vec<(f64, Scheduled)>,
    any_network: bool,
    quiet: bool,
}

fn parse_num<T: std::str::FromStr>(flag: &str, v: &str) -> Result<T, String> {
    v.parse().map_err(|_| format!("{flag}: cannot parse {v:?}"))
}

fn parse_int(flag: &str, v: &str) -> Result<u32, String> {
    let r = v.strip_prefix("0x").map_or_else(|| v.parse(), |h| u32::from_str_radix(h, 16));
    r.map_err(|_| format!("{flag}: cannot parse {v:?}"))
}

/// The period of a rate in Hz; a rate that is not a positive finite number is an error.
fn period(flag: &str, v: &str) -> Result<Duration, String> {
    let hz: f64 = parse_num(flag, v)?;
    Duration::try_from_secs_f64(1.0 / hz)
        .ok()
        .filter(|p| hz > 0.0 && !p.is_zero())
        .ok_or(format!("{flag}: {v} is not a positive rate in Hz"))
}

fn at(flag: &str, v: &str) -> Result<(String, f64), String> {
    let (what, when) = v.split_once('@').ok_or(format!("{flag}: expected VALUE@SECONDS, got {v:?}"))?;
    Ok((what.to_owned(), parse_num(flag, when)?))
}

fn joint(flag: &str, v: &str) -> Result<usize, String> {
    let j: usize = parse_num(flag, v.trim_start_matches(['J', 'j']))?;
    if (1..=6).contains(&j) { Ok(j - 1) } else { Err(format!("{flag}: joint {v} is not 1..=6")) }
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        bus: UdpMulticastConfig::default(),
        emu: EmulatorConfig { end_pose_feedback: true, ..EmulatorConfig::default() },
        duration: None,
        drop_every: 0,
        delay: Duration::ZERO,
        refuse_mode: false,
        schedule: Vec::new(),
        any_network: false,
        quiet: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || it.next().ok_or(format!("{flag} needs a value"));
        match flag.as_str() {
            "--group" => a.bus.group = parse_num(&flag, &val()?)?,
            "--port" => a.bus.port = parse_num(&flag, &val()?)?,
            "--feedback-hz" => a.emu.feedback_period = period(&flag, &val()?)?,
            "--tau-ms" => a.emu.time_constant = Duration::from_secs_f64(parse_num::<f64>(&flag, &val()?)? / 1000.0),
            "--initial" => {
                let v = val()?;
                let d: Vec<f64> = v.split(',').map(|x| parse_num(&flag, x)).collect::<Result<_, _>>()?;
                a.emu.initial_deg = d.try_into().map_err(|_| format!("{flag}: six comma-separated degrees"))?;
            }
            "--duration" => a.duration = Some(parse_num(&flag, &val()?)?),
            "--drop-every" => a.drop_every = parse_num(&flag, &val()?)?,
            "--delay-ms" => a.delay = Duration::from_secs_f64(parse_num::<f64>(&flag, &val()?)? / 1000.0),
            "--refuse-mode" => a.refuse_mode = true,
            "--errors" => {
                let (w, t) = at(&flag, &val()?)?;
                let bits = u16::try_from(parse_int(&flag, &w)?).map_err(|_| format!("{flag}: 16 bits"))?;
                a.schedule.push((t, Scheduled::Errors(bits)));
            }
            "--status" => {
                let (w, t) = at(&flag, &val()?)?;
                let code = u8::try_from(parse_int(&flag, &w)?).map_err(|_| format!("{flag}: one byte"))?;
                a.schedule.push((t, Scheduled::Status(code)));
            }
            "--silent-at" => a.schedule.push((parse_num(&flag, &val()?)?, Scheduled::Silent)),
            "--stall" => {
                let (w, t) = at(&flag, &val()?)?;
                a.schedule.push((t, Scheduled::Stall(joint(&flag, &w)?)));
            }
            "--push" => {
                let (w, t) = at(&flag, &val()?)?;
                let (j, d) = w.split_once(':').ok_or(format!("{flag}: expected J:DEG@S"))?;
                a.schedule.push((t, Scheduled::Push(joint(&flag, j)?, parse_num(&flag, d)?)));
            }
            "--bus-off-at" => a.schedule.push((parse_num(&flag, &val()?)?, Scheduled::BusOff)),
            "--driver-status" => {
                let (w, t) = at(&flag, &val()?)?;
                let (j, bits) = w.split_once(':').ok_or(format!("{flag}: expected J:BITS@S"))?;
                let bits = u8::try_from(parse_int(&flag, bits)?).map_err(|_| format!("{flag}: one byte"))?;
                a.schedule.push((t, Scheduled::DriverStatus(joint(&flag, j)?, bits)));
            }
            "--low-speed-hz" => a.emu.low_speed_period = period(&flag, &val()?)?,
            "--no-end-pose" => a.emu.end_pose_feedback = false,
            "--any-network" => a.any_network = true,
            "--quiet" => a.quiet = true,
            "--help" | "-h" => {
                println!(
                    "{}",
                    include_str!("piper-emulator.rs")
                        .lines()
                        .skip(6)
                        .take(5)
                        .map(|l| l.trim_start_matches("//! "))
                        .collect::<Vec<_>>()
                        .join("\n")
                );
                std::process::exit(0);
            }
            other => return Err(format!("unknown flag {other:?} (--help)")),
        }
    }
    a.schedule.sort_by(|x, y| x.0.total_cmp(&y.0));
    Ok(a)
}

fn loopback_only() -> bool {
    std::fs::read_dir("/sys/class/net").is_ok_and(|d| {
        let names: Vec<String> =
            d.filter_map(Result::ok).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
        names == ["lo"]
    })
}

fn main() -> ExitCode {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("piper-emulator: {e}");
            return ExitCode::from(2);
        }
    };
    if !args.any_network && !loopback_only() {
        eprintln!(
            "piper-emulator: refusing to send multicast outside a loopback-only network namespace: \
             multicast must not leave this machine. Run it in a namespace that holds only `lo`:\n  \
             ip netns add piper; ip netns exec piper ip link set lo up\n  \
             ip netns exec piper ip link set lo multicast on; \
             ip netns exec piper ip route add 224.0.0.0/4 dev lo\n  \
             ip netns exec piper <this command>\n\
             or pass --any-network to send on this namespace's network anyway."
        );
        return ExitCode::from(2);
    }
    let mut bus_config = args.bus.clone();
    bus_config.silence_after = Duration::from_secs(3600);
    let bus = match UdpMulticastBus::open(&bus_config) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("piper-emulator: {e}");
            return ExitCode::from(1);
        }
    };
    let mut emu = ArmEmulator::new(bus, args.emu);
    emu.faults.drop_every = args.drop_every;
    emu.faults.delay = args.delay;
    emu.faults.refuse_mode = args.refuse_mode;
    let start = Instant::now();
    let mut schedule = args.schedule.into_iter().peekable();
    let mut next_report = 1.0;
    // Steps at 1 kHz: commands are taken within a millisecond, feedback goes out at its own rate.
    let step = Duration::from_millis(1);
    let mut deadline = start;
    if !args.quiet {
        println!("ready group={} port={}", args.bus.group, args.bus.port);
    }
    loop {
        let now = start.elapsed();
        let secs = now.as_secs_f64();
        if args.duration.is_some_and(|d| secs >= d) {
            break;
        }
        while let Some(&(t, what)) = schedule.peek() {
            if t > secs {
                break;
            }
            schedule.next();
            match what {
                Scheduled::Errors(b) => emu.faults.errors = ArmErrors::from_bits_retain(b),
                Scheduled::Status(c) => emu.faults.arm_status = ArmStatusCode::from_u8(c),
                Scheduled::Silent => emu.faults.silent = true,
                Scheduled::Stall(j) => emu.faults.stalled[j] = true,
                Scheduled::Push(j, d) => emu.faults.push_deg[j] = d,
                Scheduled::DriverStatus(j, b) => emu.faults.driver_status[j] = DriverStatus::from_bits_retain(b),
                Scheduled::BusOff => {
                    let _ = emu.bus_mut().send_error_frame(&ErrorFrame::controller(ControllerState::BusOff));
                }
            }
            if !args.quiet {
                println!("{secs:.3} fault {what:?}");
            }
        }
        if let Err(e) = emu.step(now) {
            eprintln!("piper-emulator: {e}");
            return ExitCode::from(1);
        }
        if !args.quiet && secs >= next_report {
            next_report += 1.0;
            let s = emu.state();
            println!(
                "{secs:.3} mode {:?}/{:?} estop {} joints {:.2?} stats {:?}",
                s.ctrl_mode,
                s.move_mode,
                s.estopped,
                emu.reported_deg(),
                emu.stats()
            );
        }
        deadline += step;
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        } else {
            deadline = now;
        }
    }
    ExitCode::SUCCESS
}
