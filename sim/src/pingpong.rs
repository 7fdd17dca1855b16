//! The raw transport baseline: a two-process ping-pong over the same services, messages and
//! wait strategies as a lockstep run, with no physics and no controller. The lockstep
//! benchmark is judged against it, measured in the same session.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use eigenorbit_firmware::wire::{Command, SensorFrame, status};
use serde::Serialize;

use crate::plant_node::Latency;
use crate::runner::{Guard, wait_line};
use crate::transport::{self, Instance, PlantEndpoint, TargetEndpoint, Wait};

/// Result of one ping-pong measurement.
#[derive(Clone, Debug, Serialize)]
pub struct PingpongResult {
    /// Wait strategy.
    pub wait: String,
    /// Round trips measured.
    pub n: u64,
    /// Round trips per second.
    pub round_trips_per_second: f64,
    /// Round-trip time, µs.
    pub rtt_us: Latency,
}

/// The echoing peer: answers every frame on `inst` with a command for its tick, until a
/// shutdown frame (or 10 s without one). `sim pingpong --peer` runs it in the spawned process.
pub fn serve_peer(inst: &Instance, wait: Wait) -> Result<()> {
    let ep = TargetEndpoint::new(inst, wait)?;
    crate::outln!("READY")?;
    loop {
        match ep.sensors.recv_timeout(Duration::from_secs(10))? {
            Some(f) if f.status & status::SHUTDOWN != 0 => return Ok(()),
            Some(f) => {
                ep.command.send(Command {
                    tick: f.tick,
                    ..Command::default()
                })?;
            }
            None => bail!("pingpong peer: no ping for 10 s"),
        }
    }
}

/// Measures `n` round trips between this process and a spawned peer.
pub fn measure(exe: &std::path::Path, n: u64, wait: Wait) -> Result<PingpongResult> {
    let inst = Instance::unique("pp");
    let (tx, rx) = mpsc::channel();
    let args: Vec<String> = [
        "sim",
        "pingpong",
        "--peer",
        inst.as_str(),
        "--wait",
        &wait.to_string(),
    ]
    .map(String::from)
    .to_vec();
    let mut child = Guard::spawn(exe, &args, tx)?;
    let r = (|| -> Result<PingpongResult> {
        wait_line(&rx, "READY", Instant::now() + Duration::from_secs(30))
            .context("pingpong peer did not start")?;
        let ep = PlantEndpoint::new(&inst, wait)?;
        ep.wait_for_target(Duration::from_secs(20))?;
        let warm = (n / 10).max(100);
        let mut rtt = Vec::with_capacity(n as usize);
        let mut t_start = Instant::now();
        for k in 0..warm + n {
            if k == warm {
                t_start = Instant::now();
            }
            let t = Instant::now();
            ep.sensors.send(SensorFrame {
                tick: k,
                ..SensorFrame::default()
            })?;
            loop {
                match ep.command.recv_timeout(Duration::from_secs(2))? {
                    Some(c) if c.tick == k => break,
                    Some(_) => continue,
                    None => bail!("pingpong: no pong for tick {k}"),
                }
            }
            if k >= warm {
                rtt.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
        let secs = t_start.elapsed().as_secs_f64();
        ep.sensors.send(SensorFrame {
            status: status::SHUTDOWN,
            ..SensorFrame::default()
        })?;
        Ok(PingpongResult {
            wait: wait.to_string(),
            n,
            round_trips_per_second: n as f64 / secs,
            rtt_us: Latency::of(rtt),
        })
    })();
    let _ = child.wait_until(Instant::now() + Duration::from_secs(5));
    child.kill();
    let _ = transport::cleanup(&inst);
    r
}
