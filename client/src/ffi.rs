//! The C ABI over [`Client`]: what a controller in C, C++ or Python (ctypes) links.
//! Header: `include/msr_client.h`, generated from this file and the wire types by
//! cbindgen (the test `header` regenerates it and compares).
//!
//! Every function returns a code: [`MSR_OK`] or a positive outcome, or a negative error
//! whose message [`msr_last_error`] gives (per thread). Nothing panics across the
//! boundary: a panic inside is caught and returned as [`MSR_ERR_INTERNAL`]. A null
//! pointer where one is required is [`MSR_ERR_NULL`].

use crate::client::{Checked, Client, Start};
use crate::helpers::{self, PeriodTimer, Tick};
use crate::settings::{Lookup, Settings, number};
use crate::{CONTRACT_VERSION, ClientError};
use msr_shared::config::{RtConfig, TimeMode};
use msr_shared::instance_lock::{InstanceLock, Role};
use msr_shared::wire::{Command, ControllerStatus, ControllerTelemetry, SensorFrame};
use serde_json::json;
use std::cell::RefCell;
use std::ffi::{CStr, CString, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// The contract version this header describes (pass it in [`MsrOpenOptions::version`]).
pub const MSR_CONTRACT_VERSION: u32 = 1;

/// Success.
pub const MSR_OK: i32 = 0;
/// [`msr_read`]: a new frame; compute on it and send.
pub const MSR_FRESH: i32 = 1;
/// [`msr_read`]: no new frame this cycle (a held read): the frame is the last one.
pub const MSR_HELD: i32 = 2;
/// [`msr_read`], [`msr_wait_for_plant`]: stop, the plant ended the run.
pub const MSR_END: i32 = 3;
/// [`msr_read`]: stop, no new frame for `controller.safety.stale_cycles` cycles (or, in
/// lockstep, `lockstep_timeout_s`).
pub const MSR_STALE: i32 = 4;
/// [`msr_read`]: stop, the plant has gone (its process ended).
pub const MSR_PLANT_GONE: i32 = 5;
/// [`msr_read`], [`msr_wait_for_plant`]: stop, SIGINT or SIGTERM came.
pub const MSR_INTERRUPTED: i32 = 6;
/// [`msr_read`]: stop, an amplifier latched a fault after the controller commanded.
pub const MSR_AMP_FAULT: i32 = 7;
/// Error: a required pointer was null.
pub const MSR_ERR_NULL: i32 = -1;
/// Error: a setting (environment, scenario file, option, argument) is not usable.
pub const MSR_ERR_SETTING: i32 = -2;
/// Error: an iceoryx2 service or port could not be opened.
pub const MSR_ERR_SERVICE: i32 = -3;
/// Error: another controller or bench holds the instance's controller role.
pub const MSR_ERR_LOCK: i32 = -4;
/// Error: the plant sent nothing within the timeout.
pub const MSR_ERR_NO_PLANT: i32 = -5;
/// Error: the controller was built against another contract version.
pub const MSR_ERR_VERSION: i32 = -6;
/// Error: the call does not fit the client's state (a send after the stop).
pub const MSR_ERR_STATE: i32 = -7;
/// Error: an argument is out of range (a torque that is NaN or infinite).
pub const MSR_ERR_ARG: i32 = -8;
/// Error: the command or telemetry could not be sent (iceoryx2 refused it).
pub const MSR_ERR_SEND: i32 = -9;
/// Error: a bug inside the library (a caught panic); the message says where.
pub const MSR_ERR_INTERNAL: i32 = -10;

/// [`MsrOpenOptions::flags`]: do not install the SIGINT/SIGTERM handler (the controller
/// handles signals itself and stops on its own).
pub const MSR_OPEN_NO_SIGNALS: u32 = 1;

/// [`msr_mode`]: lockstep.
pub const MSR_MODE_LOCKSTEP: i32 = 0;
/// [`msr_mode`]: realtime.
pub const MSR_MODE_REALTIME: i32 = 1;

/// Amplifier status bit ([`SensorFrame::amp_status`]): enabled, drives torque.
pub const MSR_AMP_ENABLED: u32 = 1;
/// Amplifier status bit: the fault latch is set (cleared by [`msr_clear_faults`]).
pub const MSR_AMP_FAULTED: u32 = 2;
/// Board flag ([`SensorFrame::board_flags`]): the last frame of the run.
pub const MSR_BOARD_END_OF_RUN: u32 = 1;
/// Read flag ([`SensorFrame::read_flags`]): the read gave no new sample (held).
pub const MSR_READ_HELD: u16 = 16;

/// What [`msr_open`] is told besides the environment. A null pointer means all defaults.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct MsrOpenOptions {
    /// [`MSR_CONTRACT_VERSION`] of the header the controller was built with (0: not
    /// checked).
    pub version: u32,
    /// [`MSR_OPEN_NO_SIGNALS`] or 0.
    pub flags: u32,
    /// The law's name, for the recording and the summary (null: "external"); at most 63
    /// bytes of `[A-Za-z0-9._-]`.
    pub law: *const c_char,
    /// 1 if the law uses the LVDT's mass position for control.
    pub uses_lvdt: u32,
    /// 1 if the law adapts estimates (its telemetry's θ̂ and filter fields mean something).
    pub adapts: u32,
}

/// Counts of the run so far ([`msr_counts`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct MsrCounts {
    /// Realtime reads past the end of the plant's window.
    pub late_reads: u64,
    /// Realtime reads of a window read before.
    pub old_window_reads: u64,
    /// Sends iceoryx2 refused.
    pub send_errors: u64,
    /// Commands sent.
    pub commands: u64,
    /// Cycles (telemetry records) sent.
    pub cycles: u64,
    /// Deadline overruns.
    pub overruns: u64,
}

/// A controller's connection to its bench instance (opaque).
pub struct MsrClient {
    client: Client,
    _lock: InstanceLock,
    _rt: Option<msr_shared::rt::RtGuard>,
    telemetry: ControllerTelemetry,
    law_code: u32,
    /// Torques [`msr_send`] refused as not finite (reported in the stop event as
    /// `refused_non_finite`: the plant never saw them, but the controller computed them).
    refused_non_finite: u64,
}

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_error(msg: &str) {
    let c = CString::new(msg.replace('\0', " ")).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = c);
}

fn fail(code: i32, msg: &str) -> i32 {
    set_error(msg);
    code
}

fn client_error(e: &ClientError) -> i32 {
    let code = match e {
        ClientError::Service(_) => MSR_ERR_SERVICE,
        ClientError::Lock(_) => MSR_ERR_LOCK,
        ClientError::PlantNeverAppeared { .. } => MSR_ERR_NO_PLANT,
        ClientError::Setting { .. } => MSR_ERR_SETTING,
    };
    fail(code, &e.to_string())
}

/// Runs `f`, turning a panic into [`MSR_ERR_INTERNAL`] with its message.
fn guard(what: &str, f: impl FnOnce() -> i32) -> i32 {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(code) => code,
        Err(p) => {
            let why = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            fail(MSR_ERR_INTERNAL, &format!("{what}: internal error: {why}"))
        }
    }
}

/// The client behind `c`, or the null-pointer error.
///
/// # Safety
/// `c` is null or a pointer [`msr_open`] returned and [`msr_close`] has not freed.
unsafe fn client<'a>(c: *mut MsrClient, what: &str) -> Result<&'a mut MsrClient, i32> {
    // SAFETY: the caller's contract: null or a live client of ours, used by one thread.
    match unsafe { c.as_mut() } {
        Some(c) => Ok(c),
        None => Err(fail(MSR_ERR_NULL, &format!("{what}: the client is null"))),
    }
}

static NEVER: AtomicBool = AtomicBool::new(false);

/// The message of the last error on this thread (empty if none). The text lives until
/// the next failing call on the same thread.
#[unsafe(no_mangle)]
pub extern "C" fn msr_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// The contract version of this library.
#[unsafe(no_mangle)]
pub extern "C" fn msr_contract_version() -> u32 {
    CONTRACT_VERSION
}

/// Opens the instance the environment names (`MSR_HIL_INSTANCE`, `MSR_HIL_MODE`,
/// `MSR_HIL_SCENARIO`, `MSR_HIL_NO_RT`, set by `msr-hil run --controller CMD`): takes
/// the instance's controller role, opens the ports, installs the SIGINT/SIGTERM handler
/// (unless [`MSR_OPEN_NO_SIGNALS`]), and publishes the `start` event naming the law. On
/// success `*out` holds the client; free it with [`msr_close`].
///
/// # Safety
/// `opts` is null or points to a valid [`MsrOpenOptions`] whose `law` is null or a
/// NUL-terminated string; `out` is a valid pointer to write the client to.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_open(opts: *const MsrOpenOptions, out: *mut *mut MsrClient) -> i32 {
    guard("msr_open", || {
        if out.is_null() {
            return fail(MSR_ERR_NULL, "msr_open: out is null");
        }
        // SAFETY: the caller's contract: null or a valid options struct.
        let o = unsafe { opts.as_ref() }.copied().unwrap_or(MsrOpenOptions {
            version: 0,
            flags: 0,
            law: std::ptr::null(),
            uses_lvdt: 0,
            adapts: 0,
        });
        if o.version != 0 && o.version != CONTRACT_VERSION {
            return fail(
                MSR_ERR_VERSION,
                &format!(
                    "msr_open: the controller was built for contract version {}, this library speaks version {CONTRACT_VERSION}: rebuild it against this library's header",
                    o.version
                ),
            );
        }
        let law = if o.law.is_null() {
            "external".to_string()
        } else {
            // SAFETY: the caller's contract: a NUL-terminated string.
            match unsafe { CStr::from_ptr(o.law) }.to_str() {
                Ok(s) => s.to_string(),
                Err(_) => return fail(MSR_ERR_SETTING, "msr_open: law is not UTF-8"),
            }
        };
        if law.is_empty()
            || law.len() > 63
            || !law
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            return fail(
                MSR_ERR_SETTING,
                &format!("msr_open: law {law:?}: allowed: 1 to 63 characters from [A-Za-z0-9._-]"),
            );
        }
        let settings = match Settings::from_env() {
            Ok(s) => s,
            Err(e) => return client_error(&e),
        };
        let lock = match InstanceLock::process(&settings.instance, Role::Controller) {
            Ok(l) => l,
            Err(e) => return client_error(&ClientError::Lock(e)),
        };
        let client = match Client::open(settings) {
            Ok(c) => c,
            Err(e) => return client_error(&e),
        };
        if o.flags & MSR_OPEN_NO_SIGNALS == 0 {
            crate::client::install_signal_handler();
        }
        let s = client.settings();
        client.event(
            "start",
            json!({"mode": s.mode.name(), "law": law, "rate_hz": 1.0 / s.period_s,
                   "instance": s.instance, "uses_lvdt": o.uses_lvdt != 0,
                   "adapts": o.adapts != 0, "external": true}),
        );
        let boxed = Box::new(MsrClient {
            client,
            _lock: lock,
            _rt: None,
            telemetry: ControllerTelemetry::default(),
            law_code: MSR_EXTERNAL_LAW_CODE,
            refused_non_finite: 0,
        });
        // SAFETY: `out` was checked non-null; the caller's contract makes it writable.
        unsafe { *out = Box::into_raw(boxed) };
        MSR_OK
    })
}

/// The telemetry `law` code of a controller on this library (its name is in the `start`
/// event).
pub const MSR_EXTERNAL_LAW_CODE: u32 = 1000;

/// Applies the scenario's real-time settings for the controller (`[rt.controller]`:
/// SCHED_FIFO priority, mlockall, CPU) unless the run is without them (`MSR_HIL_NO_RT`),
/// and publishes what it got (the `rt` event the bench checks). Call it after
/// [`msr_open`], before the loop. Never fails for a setting the system refuses: that is
/// reported in the event.
///
/// # Safety
/// `c` is a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_apply_rt(c: *mut MsrClient) -> i32 {
    guard("msr_apply_rt", || {
        // SAFETY: the caller's contract.
        let c = match unsafe { client(c, "msr_apply_rt") } {
            Ok(c) => c,
            Err(e) => return e,
        };
        let s = c.client.settings();
        let realtime = s.mode == TimeMode::Realtime;
        let cfg: RtConfig = match Lookup(&s.table).get("rt.controller") {
            Some(v) => match v.clone().try_into() {
                Ok(r) => r,
                Err(e) => {
                    return fail(MSR_ERR_SETTING, &format!("rt.controller: {e}"));
                }
            },
            None => msr_shared::Scenario::default().rt.controller,
        };
        let (report, guard) = if s.realtime_settings {
            msr_shared::rt::apply(&cfg, realtime)
        } else {
            msr_shared::rt::skip(realtime)
        };
        c.client.event("rt", report.to_json());
        c._rt = Some(guard);
        MSR_OK
    })
}

/// Waits up to `timeout_s` for the plant's first frame; in realtime clears latched
/// amplifiers first. [`MSR_OK`], [`MSR_INTERRUPTED`], or [`MSR_ERR_NO_PLANT`].
///
/// # Safety
/// `c` is a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_wait_for_plant(c: *mut MsrClient, timeout_s: f64) -> i32 {
    guard("msr_wait_for_plant", || {
        // SAFETY: the caller's contract.
        let c = match unsafe { client(c, "msr_wait_for_plant") } {
            Ok(c) => c,
            Err(e) => return e,
        };
        if !(timeout_s.is_finite() && timeout_s > 0.0) {
            return fail(
                MSR_ERR_ARG,
                &format!(
                    "msr_wait_for_plant: timeout {timeout_s}: allowed: a positive number of seconds"
                ),
            );
        }
        match c
            .client
            .wait_for_plant(Duration::from_secs_f64(timeout_s), &NEVER)
        {
            Ok(Start::Ready { .. }) => MSR_OK,
            Ok(Start::Interrupted) => MSR_INTERRUPTED,
            Err(e) => client_error(&e),
        }
    })
}

/// Realtime: sleeps to the next absolute deadline (the period timer starts at the first
/// call; a cycle that ran past the next deadline counts as an overrun and the missed
/// deadlines are skipped). Lockstep: returns at once. `tick` (may be null) gets the
/// tick.
///
/// # Safety
/// `c` is a live client; `tick` is null or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_wait_period(c: *mut MsrClient, tick: *mut Tick) -> i32 {
    guard("msr_wait_period", || {
        // SAFETY: the caller's contract.
        let c = match unsafe { client(c, "msr_wait_period") } {
            Ok(c) => c,
            Err(e) => return e,
        };
        let t = c.client.wait_period();
        // SAFETY: the caller's contract: null or writable.
        if let Some(out) = unsafe { tick.as_mut() } {
            *out = t;
        }
        MSR_OK
    })
}

/// Reads the registers at the read instant into `frame` (may be null), applying the
/// contract's rules: [`MSR_FRESH`] (compute and send), [`MSR_HELD`] (no new frame: the
/// previous frame, its read flags saying why), or a stop: [`MSR_END`], [`MSR_STALE`],
/// [`MSR_PLANT_GONE`], [`MSR_INTERRUPTED`], [`MSR_AMP_FAULT`]; on a stop, call
/// [`msr_stop`] with the code. Lockstep waits for the plant's next frame.
///
/// # Safety
/// `c` is a live client; `frame` is null or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_read(c: *mut MsrClient, frame: *mut SensorFrame) -> i32 {
    guard("msr_read", || {
        // SAFETY: the caller's contract.
        let c = match unsafe { client(c, "msr_read") } {
            Ok(c) => c,
            Err(e) => return e,
        };
        let r = c.client.read_checked(&NEVER);
        // SAFETY: the caller's contract: null or writable.
        if let Some(out) = unsafe { frame.as_mut() } {
            *out = *c.client.frame();
        }
        match r {
            Checked::Fresh => MSR_FRESH,
            Checked::Held => MSR_HELD,
            Checked::Stop(s) => stop_code(s),
        }
    })
}

fn stop_code(s: ControllerStatus) -> i32 {
    match s {
        ControllerStatus::Finished => MSR_END,
        ControllerStatus::PlantGone => MSR_PLANT_GONE,
        ControllerStatus::Interrupted => MSR_INTERRUPTED,
        ControllerStatus::AmplifierFault => MSR_AMP_FAULT,
        _ => MSR_STALE,
    }
}

fn status_of(code: i32) -> Option<ControllerStatus> {
    Some(match code {
        MSR_OK | MSR_END => ControllerStatus::Finished,
        MSR_STALE => ControllerStatus::StaleSensor,
        MSR_PLANT_GONE => ControllerStatus::PlantGone,
        MSR_INTERRUPTED => ControllerStatus::Interrupted,
        MSR_AMP_FAULT => ControllerStatus::AmplifierFault,
        _ => return None,
    })
}

/// Sends this cycle's command, `torque` (N·m, after the controller's own saturation)
/// with the amplifiers enabled (`enable` = 1) or not, stamped and numbered by the
/// library, and then its telemetry: `telemetry` (may be null: a record with the decoded
/// angles and mass position and the torque) with the library's fields filled in (header,
/// frame, instants, status, law). A torque that is NaN or infinite is refused
/// ([`MSR_ERR_ARG`], nothing sent). After [`msr_stop`]: [`MSR_ERR_STATE`].
///
/// # Safety
/// `c` is a live client; `torque` points to 2 doubles; `telemetry` is null or valid.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_send(
    c: *mut MsrClient,
    torque: *const f64,
    enable: u32,
    telemetry: *const ControllerTelemetry,
) -> i32 {
    guard("msr_send", || {
        // SAFETY: the caller's contract.
        let c = match unsafe { client(c, "msr_send") } {
            Ok(c) => c,
            Err(e) => return e,
        };
        if torque.is_null() {
            return fail(MSR_ERR_NULL, "msr_send: torque is null");
        }
        if c.client.is_finished() {
            return fail(
                MSR_ERR_STATE,
                "msr_send: the controller has stopped (msr_stop)",
            );
        }
        // SAFETY: the caller's contract: two readable doubles.
        let tau = unsafe { [*torque, *torque.add(1)] };
        if !(tau[0].is_finite() && tau[1].is_finite()) {
            c.refused_non_finite += 1;
            return fail(
                MSR_ERR_ARG,
                &format!(
                    "msr_send: torque [{}, {}] is not finite: not sent (stop instead)",
                    tau[0], tau[1]
                ),
            );
        }
        let mut command = Command {
            torque: tau,
            enable: u32::from(enable != 0),
            flags: 0,
            ..Command::default()
        };
        let sent = c.client.send(&mut command);
        let t = &mut c.telemetry;
        // SAFETY: the caller's contract: null or a valid telemetry record.
        match unsafe { telemetry.as_ref() } {
            Some(given) => *t = *given,
            None => {
                let (q, xm) = helpers::decode(c.client.frame());
                *t = ControllerTelemetry {
                    q,
                    xm,
                    tau_computed: tau,
                    ..ControllerTelemetry::default()
                };
            }
        }
        t.tau_applied = tau;
        t.status = ControllerStatus::Running as u32;
        t.law = c.law_code;
        t.overruns = c.client.counts().overruns;
        let told = c.client.send_telemetry(t);
        if !sent || !told {
            return fail(
                MSR_ERR_SEND,
                "msr_send: iceoryx2 refused the command or its telemetry",
            );
        }
        MSR_OK
    })
}

/// Clears latched amplifier faults: CLEAR_FAULT commands (amplifiers disabled, zero
/// torque) until the latches are clear or `timeout_s` passes; [`msr_wait_for_plant`]
/// already does this at start-up. [`MSR_OK`] if clear, [`MSR_AMP_FAULT`] if not.
///
/// # Safety
/// `c` is a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_clear_faults(c: *mut MsrClient, timeout_s: f64) -> i32 {
    guard("msr_clear_faults", || {
        // SAFETY: the caller's contract.
        let c = match unsafe { client(c, "msr_clear_faults") } {
            Ok(c) => c,
            Err(e) => return e,
        };
        let limit = msr_shared::clock::monotonic_ns()
            + msr_shared::clock::secs_to_ns(timeout_s.clamp(0.0, 60.0));
        c.client.clear_faults(limit, &NEVER);
        if crate::rules::latched(c.client.frame()) {
            MSR_AMP_FAULT
        } else {
            MSR_OK
        }
    })
}

/// Stops: answers the frame the stop was decided on (if [`msr_read`] read one) with a
/// FINAL command (zero torque, amplifiers disabled) and the last telemetry record with
/// the stop's status, then sends the FINAL command again and publishes the `stop` event,
/// as our controller does. `reason` is the stop code [`msr_read`] returned, or [`MSR_OK`] for a
/// stop of the controller's own (the end of its run). Idempotent.
///
/// # Safety
/// `c` is a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_stop(c: *mut MsrClient, reason: i32) -> i32 {
    guard("msr_stop", || {
        // SAFETY: the caller's contract.
        let c = match unsafe { client(c, "msr_stop") } {
            Ok(c) => c,
            Err(e) => return e,
        };
        let Some(status) = status_of(reason) else {
            return fail(
                MSR_ERR_ARG,
                &format!(
                    "msr_stop: reason {reason}: allowed: MSR_OK or a stop code of msr_read (3 to 7)"
                ),
            );
        };
        c.client.stop_cycle(status, &mut c.telemetry);
        let n = c.client.counts();
        let extra = json!({"refused_non_finite": c.refused_non_finite});
        c.client
            .finish(status, status.name(), n.telemetry, n.overruns, extra);
        MSR_OK
    })
}

/// Stops (as [`msr_stop`] with [`MSR_INTERRUPTED`], if it was not called) and frees the
/// client. Null is ignored.
///
/// # Safety
/// `c` is null or a live client, not used again afterwards.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_close(c: *mut MsrClient) {
    if c.is_null() {
        return;
    }
    let _ = guard("msr_close", || {
        // SAFETY: the caller's contract: a live client of ours, not used again.
        let mut b = unsafe { Box::from_raw(c) };
        if !b.client.is_finished() {
            let n = b.client.counts();
            let s = ControllerStatus::Interrupted;
            let extra = json!({"refused_non_finite": b.refused_non_finite});
            b.client.finish(s, s.name(), n.telemetry, n.overruns, extra);
        }
        drop(b);
        MSR_OK
    });
}

/// The time mode: [`MSR_MODE_LOCKSTEP`] or [`MSR_MODE_REALTIME`] (−1 for a null client).
///
/// # Safety
/// `c` is null or a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_mode(c: *const MsrClient) -> i32 {
    // SAFETY: the caller's contract.
    match unsafe { c.as_ref() }.map(|c| c.client.mode()) {
        Some(TimeMode::Lockstep) => MSR_MODE_LOCKSTEP,
        Some(TimeMode::Realtime) => MSR_MODE_REALTIME,
        None => -1,
    }
}

/// The control period T, s (0 for a null client).
///
/// # Safety
/// `c` is null or a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_period_s(c: *const MsrClient) -> f64 {
    // SAFETY: the caller's contract.
    unsafe { c.as_ref() }.map_or(0.0, |c| c.client.settings().period_s)
}

/// The torque limits the controller must keep to, N·m (the scenario's
/// `controller.torque_limit_nm`, lowered by `controller.artificial_limit_nm`), into
/// `out[0..2]`.
///
/// # Safety
/// `c` is a live client; `out` points to 2 writable doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_torque_limit(c: *const MsrClient, out: *mut f64) -> i32 {
    // SAFETY: the caller's contract.
    let (Some(c), false) = (unsafe { c.as_ref() }, out.is_null()) else {
        return fail(MSR_ERR_NULL, "msr_torque_limit: null argument");
    };
    let l = c.client.settings().torque_limit_nm;
    // SAFETY: the caller's contract: two writable doubles.
    unsafe {
        *out = l[0];
        *out.add(1) = l[1];
    }
    MSR_OK
}

/// The number at `path` in the run's scenario (`controller.pd.kp[0]`, `controller.xmd`,
/// any table of the controller's own) into `*out`: [`MSR_OK`], or [`MSR_ERR_SETTING`]
/// if nothing (or no number) is there.
///
/// # Safety
/// `c` is a live client; `path` a NUL-terminated string; `out` writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_config_f64(
    c: *const MsrClient,
    path: *const c_char,
    out: *mut f64,
) -> i32 {
    // SAFETY: the caller's contract.
    let (Some(c), false, false) = (unsafe { c.as_ref() }, path.is_null(), out.is_null()) else {
        return fail(MSR_ERR_NULL, "msr_config_f64: null argument");
    };
    // SAFETY: the caller's contract: NUL-terminated.
    let p = unsafe { CStr::from_ptr(path) }.to_string_lossy();
    match c.client.settings().get(&p).and_then(number) {
        Some(v) => {
            // SAFETY: the caller's contract: writable.
            unsafe { *out = v };
            MSR_OK
        }
        None => fail(
            MSR_ERR_SETTING,
            &format!("msr_config_f64: no number at {p:?} in the run's scenario"),
        ),
    }
}

/// The path of the run's resolved scenario file (`MSR_HIL_SCENARIO`), empty if none. The
/// text lives as long as the client.
///
/// # Safety
/// `c` is null or a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_scenario_path(c: *const MsrClient) -> *const c_char {
    static EMPTY: &CStr = c"";
    // SAFETY: the caller's contract.
    let Some(c) = (unsafe { c.as_ref() }) else {
        return EMPTY.as_ptr();
    };
    thread_local! {
        static PATH: RefCell<CString> = RefCell::new(CString::default());
    }
    let p = c
        .client
        .settings()
        .scenario_path
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    PATH.with(|s| {
        *s.borrow_mut() = CString::new(p).unwrap_or_default();
        s.borrow().as_ptr()
    })
}

/// The run's counts so far into `*out`.
///
/// # Safety
/// `c` is a live client; `out` writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_counts(c: *const MsrClient, out: *mut MsrCounts) -> i32 {
    // SAFETY: the caller's contract.
    let (Some(c), Some(out)) = (unsafe { c.as_ref() }, unsafe { out.as_mut() }) else {
        return fail(MSR_ERR_NULL, "msr_counts: null argument");
    };
    let n = c.client.counts();
    *out = MsrCounts {
        late_reads: n.late_reads,
        old_window_reads: n.old_window_reads,
        send_errors: n.send_errors,
        commands: n.commands,
        cycles: n.telemetry,
        overruns: n.overruns,
    };
    MSR_OK
}

/// CLOCK_MONOTONIC now, ns (the clock of every stamp).
#[unsafe(no_mangle)]
pub extern "C" fn msr_now_ns() -> u64 {
    msr_shared::clock::monotonic_ns()
}

/// A resolver count to its angle, rad, in (−π, π].
#[unsafe(no_mangle)]
pub extern "C" fn msr_counts_to_angle(counts: u32) -> f64 {
    msr_shared::encoding::counts_to_angle(counts)
}

/// An LVDT code to the mass position, m.
#[unsafe(no_mangle)]
pub extern "C" fn msr_lvdt_to_position(code: i16) -> f64 {
    msr_shared::encoding::lvdt_to_position(code)
}

/// `angle` unwrapped to within ±π of `reference` (the previous sample).
#[unsafe(no_mangle)]
pub extern "C" fn msr_unwrap_near(angle: f64, reference: f64) -> f64 {
    msr_shared::encoding::unwrap_near(angle, reference)
}

/// The backward difference `(x − prev) · (1/(n·T))` over `ticks` periods of `period_s`,
/// in our measurement path's arithmetic order.
#[unsafe(no_mangle)]
pub extern "C" fn msr_backward_difference(x: f64, prev: f64, ticks: u64, period_s: f64) -> f64 {
    helpers::backward_difference(x, prev, ticks, period_s)
}

/// Decodes `frame`: joint angles into `q[0..2]` (rad, not unwrapped) and the mass
/// position into `*xm` (m).
///
/// # Safety
/// `frame` valid; `q` 2 writable doubles; `xm` writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_decode(frame: *const SensorFrame, q: *mut f64, xm: *mut f64) -> i32 {
    if frame.is_null() || q.is_null() || xm.is_null() {
        return fail(MSR_ERR_NULL, "msr_decode: null argument");
    }
    // SAFETY: the caller's contract.
    let (a, x) = helpers::decode(unsafe { &*frame });
    // SAFETY: the caller's contract: writable.
    unsafe {
        *q = a[0];
        *q.add(1) = a[1];
        *xm = x;
    }
    MSR_OK
}

/// A period timer of `period_ns` whose first deadline is one period from now (for a
/// loop of the controller's own; [`msr_wait_period`] keeps one inside the client).
#[unsafe(no_mangle)]
pub extern "C" fn msr_timer_start(period_ns: u64) -> PeriodTimer {
    PeriodTimer::start(period_ns)
}

/// Sleeps to the timer's next deadline; `tick` (may be null) gets it.
///
/// # Safety
/// `timer` valid; `tick` null or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_timer_wait(timer: *mut PeriodTimer, tick: *mut Tick) -> i32 {
    // SAFETY: the caller's contract.
    let Some(t) = (unsafe { timer.as_mut() }) else {
        return fail(MSR_ERR_NULL, "msr_timer_wait: the timer is null");
    };
    let k = t.wait();
    // SAFETY: the caller's contract: null or writable.
    if let Some(out) = unsafe { tick.as_mut() } {
        *out = k;
    }
    MSR_OK
}

/// Ends the timer's cycle at `end_ns`: 1 if it overran (the missed deadlines are
/// skipped), 0 if not, [`MSR_ERR_NULL`] for a null timer.
///
/// # Safety
/// `timer` null or valid.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn msr_timer_end_cycle(timer: *mut PeriodTimer, end_ns: u64) -> i32 {
    // SAFETY: the caller's contract.
    match unsafe { timer.as_mut() } {
        Some(t) => i32::from(t.end_cycle(end_ns)),
        None => fail(MSR_ERR_NULL, "msr_timer_end_cycle: the timer is null"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msr_shared::wire::{amp, board, read};

    #[test]
    fn the_abi_constants_are_the_wire_constants() {
        assert_eq!(MSR_CONTRACT_VERSION, CONTRACT_VERSION);
        assert_eq!(MSR_AMP_ENABLED, amp::ENABLED);
        assert_eq!(MSR_AMP_FAULTED, amp::FAULT);
        assert_eq!(MSR_BOARD_END_OF_RUN, board::END_OF_RUN);
        assert_eq!(MSR_READ_HELD, read::HELD);
    }

    #[test]
    fn errors_are_codes_with_a_message_never_a_crash() {
        // SAFETY: null clients and pointers are what is tested: each must be refused.
        unsafe {
            assert_eq!(
                msr_read(std::ptr::null_mut(), std::ptr::null_mut()),
                MSR_ERR_NULL
            );
            let msg = CStr::from_ptr(msr_last_error()).to_str().unwrap();
            assert!(msg.contains("msr_read: the client is null"), "{msg}");
            assert_eq!(
                msr_open(std::ptr::null(), std::ptr::null_mut()),
                MSR_ERR_NULL
            );
            let opts = MsrOpenOptions {
                version: CONTRACT_VERSION + 1,
                flags: MSR_OPEN_NO_SIGNALS,
                law: std::ptr::null(),
                uses_lvdt: 0,
                adapts: 0,
            };
            let mut out = std::ptr::null_mut();
            assert_eq!(msr_open(&opts, &mut out), MSR_ERR_VERSION);
            let msg = CStr::from_ptr(msr_last_error()).to_str().unwrap();
            assert!(msg.contains("contract version"), "{msg}");
            assert!(out.is_null());
            assert_eq!(msr_stop(std::ptr::null_mut(), MSR_OK), MSR_ERR_NULL);
            msr_close(std::ptr::null_mut());
        }
    }

    #[test]
    fn the_helpers_are_the_encodings() {
        assert_eq!(
            msr_counts_to_angle(153_600),
            msr_shared::encoding::counts_to_angle(153_600)
        );
        assert!((msr_counts_to_angle(153_600) - core::f64::consts::FRAC_PI_2).abs() < 1e-15);
        assert_eq!(
            msr_lvdt_to_position(100),
            msr_shared::encoding::lvdt_to_position(100)
        );
        assert_eq!(
            msr_backward_difference(1.0, 0.5, 1, 0.5e-3),
            0.5 * (1.0 / 0.5e-3)
        );
    }
}
