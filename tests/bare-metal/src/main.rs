//! vla-corrector-core on bare metal: a Cortex-M4F firmware for QEMU's `mps2-an386` board
//! (`thumbv7em-none-eabihf`), which also builds for `thumbv8m.main-none-eabihf` and runs on the
//! Cortex-M33 of QEMU's `mps2-an505` (`.cargo/config.toml`) or, with the feature `mps3-an547`, on the
//! Cortex-M55 of its `mps3-an547` (the memory maps in `build.rs`).
//!
//! It runs `Detector::<15>` with the presets `paper` and `reference_eval` over 4,000 deterministic
//! scores, the standalone score over a `1 x 512` latent, and 1,000 steps of a `Monitor` with a small
//! linear predictor (`L = 4, D = 16, A = 3, k = 2`) over a static buffer; checks that every report is
//! bit for bit what the same workload gives on the host (`build.rs`); and prints the cost of each call
//! through semihosting. With the feature `corrector` it also runs the golden corrector cases of the
//! torch reference (`src/corrector.rs`: forward, the OGG gradient, guided updates and Euler loops), bit
//! for bit against the host's portable kernel; that build links under `panic-never` too. Any error
//! or difference exits QEMU with a non-zero status.
//!
//! The cost is counted in instructions: QEMU runs with `-icount shift=0` (each instruction advances
//! virtual time by exactly 1 ns), SysTick counts virtual time on the core clock, and a calibration
//! loop of known length converts ticks into instructions. QEMU models no pipeline, caches or wait
//! states, so these are instruction counts, not cycles.
//!
//! With the feature `panic-never` the panic handler calls a function that exists nowhere: the firmware
//! then links only if no panic path is reachable from anything it runs.
#![no_std]
#![no_main]

#[cfg(feature = "corrector")]
mod corrector;
mod workload;

/// The host's results (`build.rs`).
mod expected {
    use crate::workload::Tally;

    include!(concat!(env!("OUT_DIR"), "/expected.rs"));
}

/// The golden corrector cases and the digests of the host's results (`build.rs`).
#[cfg(feature = "corrector")]
mod corrector_cases {
    include!(concat!(env!("OUT_DIR"), "/corrector_cases.rs"));
}

use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::entry;
use cortex_m_semihosting::debug;
use cortex_m_semihosting::hio::{self, HostStream};
use vla_corrector_core::{Detector, DetectorConfig};

use workload::{Failure, Stopwatch, Tally};

/// SysTick counts down from this value (its 24-bit maximum) and wraps.
const RELOAD: u32 = 0x00FF_FFFF;
/// Iterations of the calibration loop (two instructions each).
const CALIBRATION_ITERATIONS: u32 = 1_000_000;
/// Instructions the calibration loop executes.
const CALIBRATION_INSTRUCTIONS: u64 = 2 * CALIBRATION_ITERATIONS as u64;
/// Calls of the standalone score that are timed together.
const SCORE_CALLS: u32 = 20;

/// SysTick as a clock of the core's (virtual) time, calibrated in instructions.
///
/// Intervals are computed modulo 2^24 ticks, so a timed region must stay under 2^24 ticks: about
/// 670 million instructions on the AN386 (25 MHz core clock, 40 instructions a tick), 840 million on
/// the AN505 (20 MHz, 50), 520 million on the AN547 (32 MHz, 31.25); the longest one here (4,000
/// detector steps, about 17 million instructions) is a thirtieth of the least.
struct Clock {
    /// Owned so that nothing else reconfigures the timer.
    _syst: SYST,
    /// Ticks the calibration loop took.
    calibration_ticks: u64,
    /// Ticks a second run of the same loop took: equal up to the tick phase when time counts
    /// instructions, different when it follows the host's real time (QEMU without `-icount`).
    repeat_ticks: u64,
}

impl Clock {
    /// Starts SysTick on the core clock and calibrates it.
    fn start(mut syst: SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(RELOAD);
        syst.clear_current();
        syst.enable_counter();
        let mut runs = [0; 2];
        for ticks in &mut runs {
            let start = Self::now();
            countdown(CALIBRATION_ITERATIONS);
            *ticks = Self::ticks_since(start);
        }
        let [calibration_ticks, repeat_ticks] = runs;
        Self { _syst: syst, calibration_ticks, repeat_ticks }
    }

    /// Whether the two calibration runs agree to a tick: time counts instructions.
    fn counts_instructions(&self) -> bool {
        self.calibration_ticks > 0 && self.calibration_ticks.abs_diff(self.repeat_ticks) <= 1
    }

    /// The current SysTick value (it counts down).
    fn now() -> u32 {
        SYST::get_current()
    }

    /// Ticks since `start` (a value of [`Clock::now`]), assuming fewer than 2^24 have passed.
    fn ticks_since(start: u32) -> u64 {
        u64::from(start.wrapping_sub(Self::now()) & RELOAD)
    }

    /// `ticks` in tenths of an instruction (0 if the calibration failed).
    fn tenths(&self, ticks: u64) -> u64 {
        (ticks * CALIBRATION_INSTRUCTIONS * 10).checked_div(self.calibration_ticks).unwrap_or(0)
    }
}

/// Exactly `2 * iterations` instructions (`iterations >= 1`): a countdown in a register.
fn countdown(iterations: u32) {
    // SAFETY: the loop touches one register (declared clobbered via `inout`) and the flags (not
    // preserved: `preserves_flags` is absent); no memory, no stack. It ends because `subs` reaches 0.
    unsafe {
        core::arch::asm!(
            "2:",
            "subs {n}, {n}, #1",
            "bne 2b",
            n = inout(reg) iterations => _,
            options(nomem, nostack),
        );
    }
}

/// Times every call individually, in SysTick ticks: the sum and the longest call.
struct PerCall {
    calls: u64,
    total: u64,
    longest: u64,
}

impl PerCall {
    /// No calls yet.
    const fn new() -> Self {
        Self { calls: 0, total: 0, longest: 0 }
    }
}

impl Stopwatch for PerCall {
    fn time<R>(&mut self, f: impl FnOnce() -> R) -> R {
        let start = Clock::now();
        let result = f();
        let ticks = Clock::ticks_since(start);
        self.calls += 1;
        self.total += ticks;
        self.longest = self.longest.max(ticks);
        result
    }
}

/// One line of output, assembled without `core::fmt` (whose code can reach panics).
struct Line {
    buf: [u8; 200],
    len: usize,
}

impl Line {
    /// An empty line.
    const fn new() -> Self {
        Self { buf: [0; 200], len: 0 }
    }

    /// Appends `text` (cut off at the buffer's end).
    fn text(&mut self, text: &str) -> &mut Self {
        for &byte in text.as_bytes() {
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = byte;
                self.len += 1;
            }
        }
        self
    }

    /// Appends `value` in decimal.
    fn uint(&mut self, mut value: u64) -> &mut Self {
        let mut digits = [0u8; 20];
        let mut start = digits.len();
        loop {
            start -= 1;
            if let Some(digit) = digits.get_mut(start) {
                *digit = b'0' + (value % 10) as u8;
            }
            value /= 10;
            if value == 0 || start == 0 {
                break;
            }
        }
        // ASCII digits only: always valid UTF-8.
        self.text(core::str::from_utf8(digits.get(start..).unwrap_or_default()).unwrap_or_default())
    }

    /// Appends `tenths / 10` with one decimal.
    fn tenths(&mut self, tenths: u64) -> &mut Self {
        self.uint(tenths / 10).text(".").uint(tenths % 10)
    }

    /// Appends `value` in hexadecimal (16 digits, `0x` prefix).
    fn hex(&mut self, value: u64) -> &mut Self {
        self.text("0x");
        for shift in (0..16).rev() {
            let nibble = ((value >> (4 * shift)) & 0xF) as u8;
            let digit = if nibble < 10 { b'0' + nibble } else { b'a' + nibble - 10 };
            self.text(core::str::from_utf8(&[digit]).unwrap_or_default());
        }
        self
    }

    /// Writes the line and a newline to the host's stdout, and empties it.
    fn print(&mut self, out: &mut HostStream) {
        self.text("\n");
        // Nothing to do about a failed write: the exit status still reports the outcome.
        let _ = out.write_all(self.buf.get(..self.len).unwrap_or_default());
        self.len = 0;
    }
}

/// Prints `what` and ends the program with a failure status.
fn fail(out: &mut HostStream, what: &str) -> ! {
    Line::new().text("FAILED: ").text(what).print(out);
    exit(debug::EXIT_FAILURE)
}

/// Ends the program through semihosting (QEMU exits with 0 for success, 1 for failure).
fn exit(status: debug::ExitStatus) -> ! {
    debug::exit(status);
    // Only reached without a semihosting host (real hardware without a debugger).
    loop {
        cortex_m::asm::wfi();
    }
}

/// `tally` and `host` differ: prints both and fails.
fn check(out: &mut HostStream, what: &str, tally: &Tally, host: &Tally) {
    if tally != host {
        for (side, t) in [("target", tally), ("host  ", host)] {
            Line::new()
                .text(what)
                .text(" ")
                .text(side)
                .text(": steps ")
                .uint(t.steps.into())
                .text(", interrupts ")
                .uint(t.interrupts.into())
                .text(", recoveries ")
                .uint(t.recoveries.into())
                .text(", digest ")
                .hex(t.digest)
                .print(out);
        }
        fail(out, "the target's reports differ from the host's");
    }
}

/// The detector preset `config`: every report checked against the host, then the mean cost of a step
/// over a loop that does nothing else, and the longest single step.
fn detector(out: &mut HostStream, clock: &Clock, name: &str, config: DetectorConfig, host: &Tally) {
    let mut per_step = PerCall::new();
    let tally = workload::detector_run(config, &mut per_step).unwrap_or_else(|e| fail(out, e.message()));
    check(out, name, &tally, host);

    let Ok(mut detector) = Detector::<{ workload::WINDOW }>::new(config) else {
        fail(out, Failure::DetectorConfig.message())
    };
    let mut events = Tally::EMPTY;
    let start = Clock::now();
    for score in &workload::SCORES {
        match detector.step(*score) {
            Ok(report) => events.count(report.event),
            Err(_) => fail(out, Failure::DetectorStep.message()),
        }
    }
    let ticks = Clock::ticks_since(start);
    if (events.interrupts, events.recoveries) != (host.interrupts, host.recoveries) {
        fail(out, "the timed detector loop counted other events than the host");
    }
    let mean = clock.tenths(ticks) / workload::DETECTOR_STEPS as u64;
    Line::new()
        .text("detector ")
        .text(name)
        .text(": ")
        .uint(host.steps.into())
        .text(" steps (")
        .uint(host.undefined.into())
        .text(" undefined), ")
        .uint(host.interrupts.into())
        .text(" interrupts, ")
        .uint(host.recoveries.into())
        .text(" recoveries; ")
        .tenths(mean)
        .text(" instructions/step, longest step ")
        .uint(clock.tenths(per_step.longest) / 10)
        .text(" (one SysTick tick = ")
        .tenths(clock.tenths(1))
        .text(")")
        .print(out);
}

/// Every golden corrector case on the default kernel (the portable one here): its outputs checked
/// against the host's digest, the forward pass and the guided Euler loop timed. The case and the
/// buffer pass through `black_box`, so that the optimizer cannot fold the cases' shapes into the
/// corrector: the `panic-never` link check holds for any shapes and buffer, not only for these.
#[cfg(feature = "corrector")]
fn correctors(out: &mut HostStream, clock: &Clock) {
    use core::hint::black_box;

    let Some(buf) = cortex_m::singleton!(: [f32; corrector_cases::BUFFER] = [0.0; corrector_cases::BUFFER]) else {
        fail(out, "corrector buffer already taken")
    };
    for (case, host) in corrector_cases::CASES.iter().zip(corrector_cases::DIGESTS) {
        let (mut forward, mut euler) = (PerCall::new(), PerCall::new());
        let kernel = vla_corrector_core::Blocked::new();
        let outputs = corrector::run(black_box(case), kernel, black_box(&mut buf[..]), &mut forward, &mut euler)
            .unwrap_or_else(|e| fail(out, e.message()));
        if corrector::digest(&outputs) != host {
            Line::new()
                .text("corrector ")
                .text(case.name)
                .text(": target digest ")
                .hex(corrector::digest(&outputs))
                .text(", host ")
                .hex(host)
                .print(out);
            fail(out, "the target's corrector outputs differ from the host's");
        }
        let mut line = Line::new();
        line.text("corrector ").text(case.name).text(" (L=").uint((case.z.len() / case.dims[0].max(1)) as u64);
        line.text(" D=").uint(case.dims[0] as u64).text(" A=").uint(case.dims[1] as u64).text(" widths");
        for w in case.widths {
            line.text(" ").uint(*w as u64);
        }
        line.text("): forward ").uint(clock.tenths(forward.total) / 10).text(" instructions, guided Euler (");
        line.uint(case.steps as u64)
            .text(" steps) ")
            .uint(clock.tenths(euler.total) / 10)
            .text(" instructions")
            .print(out);
    }
}

#[entry]
fn main() -> ! {
    let Ok(mut out) = hio::hstdout() else { exit(debug::EXIT_FAILURE) };
    let Some(peripherals) = cortex_m::Peripherals::take() else { fail(&mut out, "peripherals already taken") };
    let clock = Clock::start(peripherals.SYST);
    Line::new()
        .text("vla-corrector-core on ")
        .text(env!("VLA_BARE_METAL_TARGET"))
        .text(", SysTick on the core clock: a loop of ")
        .uint(CALIBRATION_INSTRUCTIONS)
        .text(" instructions took ")
        .uint(clock.calibration_ticks)
        .text(" and ")
        .uint(clock.repeat_ticks)
        .text(" ticks; costs below in instructions")
        .print(&mut out);
    if !clock.counts_instructions() {
        fail(
            &mut out,
            "the calibration runs disagree: time does not count instructions (run QEMU with -icount shift=0)",
        );
    }

    detector(&mut out, &clock, "paper", DetectorConfig::paper(), &expected::PAPER);
    detector(&mut out, &clock, "reference_eval", DetectorConfig::reference_eval(), &expected::REFERENCE_EVAL);

    for ((arithmetic, still, what), host) in workload::SCORE_RUNS.into_iter().zip(expected::SCORE_BITS) {
        let start = Clock::now();
        for _ in 0..SCORE_CALLS {
            match workload::standalone_score(arithmetic, still) {
                Ok(bits) if bits == host => {}
                Ok(_) => fail(&mut out, "the standalone score differs from the host's"),
                Err(e) => fail(&mut out, e.message()),
            }
        }
        let per_call = clock.tenths(Clock::ticks_since(start)) / u64::from(SCORE_CALLS);
        Line::new()
            .text("score 1 x ")
            .uint(workload::SCORE_LEN as u64)
            .text(" (")
            .text(what)
            .text("): ")
            .tenths(per_call)
            .text(" instructions/call, ")
            .tenths(per_call / workload::SCORE_LEN as u64)
            .text(" per latent number")
            .print(&mut out);
    }

    let Some(storage) = cortex_m::singleton!(: [f32; workload::MONITOR_STORAGE] = [0.0; workload::MONITOR_STORAGE])
    else {
        fail(&mut out, "monitor storage already taken")
    };
    let mut per_step = PerCall::new();
    let tally = workload::monitor_run(storage, &mut per_step).unwrap_or_else(|e| fail(&mut out, e.message()));
    check(&mut out, "monitor", &tally, &expected::MONITOR);
    Line::new()
        .text("monitor L=")
        .uint(workload::TOKENS as u64)
        .text(" D=")
        .uint(workload::DIM as u64)
        .text(" A=")
        .uint(workload::ACTION as u64)
        .text(" k=")
        .uint(workload::K as u64)
        .text(" paper: ")
        .uint(tally.steps.into())
        .text(" steps, ")
        .uint(tally.interrupts.into())
        .text(" interrupts, ")
        .uint(tally.recoveries.into())
        .text(" recoveries; ")
        .tenths(clock.tenths(per_step.total) / per_step.calls.max(1))
        .text(" instructions/step, longest step ")
        .uint(clock.tenths(per_step.longest) / 10)
        .print(&mut out);

    #[cfg(feature = "corrector")]
    correctors(&mut out, &clock);

    Line::new().text("OK: every result matches the host bit for bit").print(&mut out);
    exit(debug::EXIT_SUCCESS)
}

/// Link check: a panic path reachable from the firmware makes the link fail on this undefined symbol.
#[cfg(feature = "panic-never")]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    unsafe extern "C" {
        /// Deliberately defined nowhere.
        fn vla_bare_metal_error_a_panic_path_is_reachable() -> !;
    }
    // SAFETY: never executed: a firmware that could reach this call does not link.
    unsafe { vla_bare_metal_error_a_panic_path_is_reachable() }
}

/// Without the link check: report the panic's location and fail.
#[cfg(not(feature = "panic-never"))]
#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    let Ok(mut out) = hio::hstdout() else { exit(debug::EXIT_FAILURE) };
    let mut line = Line::new();
    line.text("PANIC");
    if let Some(location) = info.location() {
        line.text(" at ").text(location.file()).text(":").uint(location.line().into());
    }
    line.print(&mut out);
    exit(debug::EXIT_FAILURE)
}
