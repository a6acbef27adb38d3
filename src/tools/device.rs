//! `msr-hil status` and `msr-hil reset`: the clients of the plant daemons' device service
//! ([`msr_shared::device`]).
//!
//! `status` finds this user's instances from the instance locks (which process holds each
//! plant and controller) and asks each plant daemon for its status; `reset --instance
//! NAME` asks a standing daemon (`plant-daemon --serve`) to return its plant to the
//! initial state.

use anyhow::bail;
use iceoryx2::prelude::PortFactory as _;
use msr_shared::clock::secs_text;
use msr_shared::device::{DeviceRequest, DeviceResponse, op, open_device_service, status};
use msr_shared::instance_lock::{HeldRole, Role, held_roles, locks_dir};
use msr_shared::seconds::{Seconds, VALUE_NAME};
use msr_shared::services::{ServiceNames, create_node};
use msr_shared::wire::{amp, board};
use std::time::{Duration, Instant};

/// Arguments of `msr-hil status`.
#[derive(Debug, Clone, clap::Args)]
pub struct StatusCli {
    /// Only this instance (an error, exit 1, if no plant daemon runs on it).
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Seconds to wait for each daemon's answer.
    #[arg(long, value_name = VALUE_NAME, default_value = "2", allow_negative_numbers = true,
          value_parser = TIMEOUT)]
    pub timeout: Duration,
    /// Print the answers as JSON (one object per instance, in an array).
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `msr-hil reset`.
#[derive(Debug, Clone, clap::Args)]
pub struct ResetCli {
    /// The instance of a standing plant daemon (`plant-daemon --serve`).
    #[arg(long, value_name = "NAME")]
    pub instance: String,
    /// The state to return to: `initial` (the default: the scenario's initial state) or a
    /// state the daemon's scenario names in `[states.NAME]`.
    #[arg(long, value_name = "STATE")]
    pub state: Option<String>,
    /// Reset even while a controller has the amplifiers enabled (they are disabled, the
    /// controller then stops on the amplifier fault or stale frames of its own rules).
    #[arg(long)]
    pub force: bool,
    /// Seconds to wait for the daemon's answer.
    #[arg(long, value_name = VALUE_NAME, default_value = "5", allow_negative_numbers = true,
          value_parser = TIMEOUT)]
    pub timeout: Duration,
}

/// `--timeout` of `status` and `reset`: up to 10 minutes.
const TIMEOUT: Seconds = Seconds::positive(600.0);

/// Sends one request to the plant daemon of `instance` and waits for its answer.
pub fn request(
    instance: &str,
    req: DeviceRequest,
    timeout: Duration,
) -> anyhow::Result<DeviceResponse> {
    let names = ServiceNames::new(instance)?;
    let node = create_node(&format!("status-{}-{}", std::process::id(), instance))?;
    let service = open_device_service(&node, &names)?;
    let start = Instant::now();
    while service.dynamic_config().number_of_servers() == 0 {
        if start.elapsed() > timeout {
            bail!(
                "no plant daemon answers on instance {instance:?} (waited {} s): start one \
                 with `plant-daemon --serve --instance {instance}` (or `systemctl start \
                 msr-plant@{instance}`), or see `msr-hil status` for what runs",
                secs_text(timeout.as_secs_f64())
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let client = service
        .client_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot create a device client: {e:?}"))?;
    let pending = client
        .send_copy(req)
        .map_err(|e| anyhow::anyhow!("cannot send the request: {e:?}"))?;
    loop {
        match pending.receive() {
            Ok(Some(r)) => return Ok(*r.payload()),
            Ok(None) => {}
            Err(e) => bail!("cannot receive the plant daemon's answer: {e:?}"),
        }
        if start.elapsed() > timeout + msr_shared::device::ANSWER_SLACK {
            bail!(
                "the plant daemon of instance {instance:?} did not answer within {} s",
                secs_text(timeout.as_secs_f64())
            );
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// An amplifier status word in words: `enabled`, `disabled`, `FAULT (watchdog)`, ...
pub fn amp_text(s: u32) -> String {
    if s & amp::FAULT != 0 {
        let mut causes = Vec::new();
        if s & amp::WATCHDOG != 0 {
            causes.push("watchdog");
        }
        if s & amp::TRIP != 0 {
            causes.push("trip");
        }
        if s & amp::BAD_COMMAND != 0 {
            causes.push("bad command");
        }
        format!("FAULT ({})", causes.join(", "))
    } else if s & amp::ENABLED != 0 {
        "enabled".into()
    } else {
        "disabled".into()
    }
}

/// Seconds as `1 h 02 min 03 s`, `4 min 05 s` or `6.2 s`.
pub fn uptime_text(s: f64) -> String {
    let t = s.max(0.0) as u64;
    match (t / 3600, (t / 60) % 60, t % 60) {
        (0, 0, _) => format!("{s:.1} s"),
        (0, m, sec) => format!("{m} min {sec:02} s"),
        (h, m, sec) => format!("{h} h {m:02} min {sec:02} s"),
    }
}

/// One instance as `msr-hil status` prints it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct InstanceStatus {
    /// The instance.
    pub instance: String,
    /// Who holds its plant, e.g. `plant-daemon (pid 12)` (None: no plant holds it).
    pub plant: Option<String>,
    /// Who holds its controller.
    pub controller: Option<String>,
    /// A standing device (`plant-daemon --serve`).
    pub serving: Option<bool>,
    /// Time mode.
    pub mode: Option<&'static str>,
    /// Scenario name.
    pub scenario: Option<String>,
    /// Daemon uptime, s.
    pub uptime_s: Option<f64>,
    /// Plant time, s.
    pub plant_time_s: Option<f64>,
    /// A controller is connected (publishes commands).
    pub controller_connected: Option<bool>,
    /// Amplifier states in words.
    pub amplifiers: Option<[String; 2]>,
    /// The watchdog has tripped (board flag).
    pub watchdog_tripped: Option<bool>,
    /// Active fault slots (count).
    pub active_faults: Option<u32>,
    /// Plant-truth subscribers (recorders).
    pub recorders: Option<u32>,
    /// Subscribers of the viewers' services (`watch`, `live`).
    pub viewers: Option<u32>,
    /// Watchdog trips, resets and controllers seen since the daemon started.
    pub watchdog_trips: Option<u64>,
    /// Resets since start.
    pub resets: Option<u64>,
    /// Controllers seen since start.
    pub controllers_seen: Option<u64>,
    /// The last few events (oldest first), one line each: `source kind key=value ...`.
    pub last_events: Option<Vec<String>>,
    /// The recorders and viewers attached, by their iceoryx2 node names (e.g.
    /// `msr-hil-recorder-bench1 (pid 12)`, `watch-13-bench1 (pid 13)`).
    pub attached: Option<Vec<String>>,
    /// Why the daemon could not be asked.
    pub error: Option<String>,
}

impl InstanceStatus {
    fn from(instance: &str, roles: &[HeldRole], answer: anyhow::Result<DeviceResponse>) -> Self {
        let who = |role| {
            roles
                .iter()
                .find(|h| h.instance == instance && h.role == role)
                .map(|h| format!("{} (pid {})", h.program, h.pid))
        };
        let mut s = InstanceStatus {
            instance: instance.to_string(),
            plant: who(Role::Plant),
            controller: who(Role::Controller),
            serving: None,
            mode: None,
            scenario: None,
            uptime_s: None,
            plant_time_s: None,
            controller_connected: None,
            amplifiers: None,
            watchdog_tripped: None,
            active_faults: None,
            recorders: None,
            viewers: None,
            watchdog_trips: None,
            resets: None,
            controllers_seen: None,
            last_events: None,
            attached: None,
            error: None,
        };
        match answer {
            Ok(r) => {
                s.serving = Some(r.serving != 0);
                s.mode = Some(if r.mode == 1 { "lockstep" } else { "realtime" });
                s.scenario = Some(r.scenario().to_string());
                s.uptime_s = Some(r.uptime_s);
                s.plant_time_s = Some(r.plant_time_s);
                s.controller_connected = Some(r.command_publishers > 0);
                s.amplifiers = Some([amp_text(r.amp_status[0]), amp_text(r.amp_status[1])]);
                s.watchdog_tripped = Some(r.board_flags & board::WATCHDOG_TRIPPED != 0);
                s.active_faults = Some(r.active_faults.count_ones());
                s.recorders = Some(r.truth_subscribers);
                s.viewers = Some(r.view_subscribers);
                s.watchdog_trips = Some(r.watchdog_trips);
                s.resets = Some(r.resets);
                s.controllers_seen = Some(r.controllers_seen);
                s.last_events = Some(
                    r.events()
                        .lines()
                        .filter(|l| !l.is_empty())
                        .map(String::from)
                        .collect(),
                );
                s.attached = Some(
                    r.attached()
                        .split(", ")
                        .filter(|l| !l.is_empty())
                        .map(String::from)
                        .collect(),
                );
            }
            Err(e) => s.error = Some(msr_shared::errors::chain_text(e.as_ref())),
        }
        s
    }

    /// The instance as text, one line per topic.
    pub fn text(&self) -> String {
        let mut t = format!("instance {}", self.instance);
        let Some(serving) = self.serving else {
            t.push_str(&format!(
                ": plant {}, controller {}; {}\n",
                self.plant.as_deref().unwrap_or("none"),
                self.controller.as_deref().unwrap_or("none"),
                self.error.as_deref().unwrap_or("no answer")
            ));
            return t;
        };
        t.push_str(&format!(
            ": {} ({}), {} mode, scenario {}, up {}, plant time {:.3} s\n",
            self.plant.as_deref().unwrap_or("plant-daemon"),
            if serving {
                "standing device"
            } else {
                "a run's plant"
            },
            self.mode.unwrap_or("?"),
            self.scenario.as_deref().unwrap_or("?"),
            uptime_text(self.uptime_s.unwrap_or(0.0)),
            self.plant_time_s.unwrap_or(0.0),
        ));
        t.push_str(&format!(
            "  controller: {}\n",
            match (self.controller_connected, &self.controller) {
                (Some(true), Some(c)) => format!("connected, {c}"),
                (Some(true), None) => "connected".into(),
                (_, Some(c)) => format!("{c} holds the role, not connected"),
                _ => "none connected".into(),
            }
        ));
        if let Some([a, b]) = &self.amplifiers {
            t.push_str(&format!(
                "  amplifiers: {a}, {b}; watchdog {}\n",
                if self.watchdog_tripped == Some(true) {
                    "TRIPPED"
                } else {
                    "not tripped"
                }
            ));
        }
        t.push_str(&format!(
            "  active faults: {}; recorders attached: {}; viewers attached: {}\n",
            self.active_faults.unwrap_or(0),
            self.recorders.unwrap_or(0),
            self.viewers.unwrap_or(0)
        ));
        if let Some(a) = self.attached.as_ref().filter(|a| !a.is_empty()) {
            t.push_str(&format!("  attached: {}\n", a.join(", ")));
        }
        t.push_str(&format!(
            "  since start: {} controllers, {} watchdog trips, {} resets\n",
            self.controllers_seen.unwrap_or(0),
            self.watchdog_trips.unwrap_or(0),
            self.resets.unwrap_or(0)
        ));
        match self.last_events.as_deref() {
            Some([]) | None => t.push_str(&format!(
                "  last events: {}\n",
                if self.mode == Some("lockstep") {
                    "none shown (a lockstep run has no viewers' relay)"
                } else {
                    "none yet"
                }
            )),
            Some(ev) => {
                t.push_str("  last events:\n");
                for e in ev {
                    t.push_str(&format!("    {e}\n"));
                }
            }
        }
        t
    }
}

/// `msr-hil status`: exit code 0 (listed, possibly nothing), 1 (`--instance` given and
/// nothing answers there), 2 (bad command line).
pub fn status_main(cli: &StatusCli) -> u8 {
    let timeout = cli.timeout;
    if let Some(i) = &cli.instance
        && let Err(e) = msr_shared::services::validate_instance(i)
    {
        eprintln!("msr-hil status: {e}");
        return 2;
    }
    let roles = match held_roles() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("msr-hil status: {e}");
            return 1;
        }
    };
    let mut instances: Vec<String> = roles.iter().map(|h| h.instance.clone()).collect();
    instances.dedup();
    if let Some(i) = &cli.instance {
        instances = vec![i.clone()];
    }
    let dir = locks_dir().map_or_else(|_| "?".into(), |d| d.display().to_string());
    if instances.is_empty() {
        if cli.json {
            println!("[]");
        } else {
            println!(
                "no bench instance runs on this box for this user (no instance lock is held in \
                 {dir}); start a standing device with `plant-daemon --serve --instance NAME`"
            );
        }
        return 0;
    }
    let mut list = Vec::new();
    for i in &instances {
        let has_plant = roles
            .iter()
            .any(|h| &h.instance == i && h.role == Role::Plant);
        let answer = if has_plant || cli.instance.is_some() {
            request(
                i,
                DeviceRequest {
                    op: op::STATUS,
                    ..Default::default()
                },
                timeout,
            )
        } else {
            Err(anyhow::anyhow!(
                "no plant daemon holds this instance (a controller waiting for its plant?)"
            ))
        };
        list.push(InstanceStatus::from(i, &roles, answer));
    }
    if cli.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&list).unwrap_or_else(|_| "[]".into())
        );
    } else {
        for s in &list {
            print!("{}", s.text());
        }
    }
    match (&cli.instance, list.first()) {
        (Some(i), Some(s)) if s.error.is_some() => {
            eprintln!(
                "msr-hil status: instance {i:?}: {}",
                s.error.as_deref().unwrap_or("")
            );
            1
        }
        _ => 0,
    }
}

/// `msr-hil reset`: exit code 0 (reset), 1 (refused, not applied, or no daemon), 2 (bad
/// command line).
pub fn reset_main(cli: &ResetCli) -> u8 {
    let timeout = cli.timeout;
    if let Err(e) = msr_shared::services::validate_instance(&cli.instance) {
        eprintln!("msr-hil reset: {e}");
        return 2;
    }
    if let Some(st) = &cli.state
        && let Err(e) = msr_shared::states::validate_name(st)
    {
        eprintln!("msr-hil reset: --state: {e}");
        return 2;
    }
    let req = DeviceRequest::reset(cli.state.as_deref(), cli.force);
    match request(&cli.instance, req, timeout) {
        Ok(r) if r.status == status::OK => {
            println!(
                "msr-hil reset: instance {}: {} (plant time {:.3} s)",
                cli.instance,
                r.message(),
                r.plant_time_s
            );
            0
        }
        Ok(r) => {
            eprintln!("msr-hil reset: instance {}: {}", cli.instance, r.message());
            1
        }
        Err(e) => {
            eprintln!(
                "msr-hil reset: {}",
                msr_shared::errors::chain_text(e.as_ref())
            );
            1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn amplifier_words_and_uptimes_read_as_words() {
        assert_eq!(amp_text(0), "disabled");
        assert_eq!(amp_text(amp::ENABLED), "enabled");
        assert_eq!(amp_text(amp::FAULT | amp::WATCHDOG), "FAULT (watchdog)");
        assert_eq!(uptime_text(6.24), "6.2 s");
        assert_eq!(uptime_text(245.0), "4 min 05 s");
        assert_eq!(uptime_text(3723.0), "1 h 02 min 03 s");
    }
}
