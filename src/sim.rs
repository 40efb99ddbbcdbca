//! Virtual-time station: the real program and the simulated plant stepped in lockstep on one
//! thread, with a synchronous store behind the ledger port. Tests, replays and the accuracy
//! benchmark use it: fast (no sleeping) and deterministic for a given plant seed. A
//! [`TraceSink`] can record its scans as the scan thread's trace hook does.

use plant::Plant;
use plc::events::Event;
use plc::image::{InputImage, OutputImage, ServoCommand};
use plc::ledger::{FeedResult, FeedStore, LedgerAck, LedgerRequest, NullStore};
use plc::program::{Command, Program, ScanIo, Tick};
use plc::rations::{FixedRation, RationPolicy};
use plc::scan::{TraceEntry, TraceSink};

/// A servo command as it left the program, with its scan time.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedCommand {
    pub t_ms: f64,
    pub command: ServoCommand,
}

/// The program and the plant in virtual time.
#[derive(Debug)]
pub struct Lockstep {
    pub program: Program,
    pub plant: Plant,
    pub inputs: InputImage,
    pub outputs: OutputImage,
    /// Virtual monotonic time, ms.
    pub t_ms: f64,
    /// Wall-clock time at t = 0, ms since the epoch.
    pub wall0_ms: i64,
    pub period_ms: f64,
    io: ScanIo,
    store: Box<dyn FeedStore>,
    /// Every event so far.
    pub events: Vec<Event>,
    /// Every servo command so far.
    pub commands: Vec<TimedCommand>,
    /// Every feed result so far.
    pub results: Vec<FeedResult>,
    /// Pending commands for the next scan.
    pending: Vec<Command>,
    /// Fail ledger writes (simulates a broken store without one).
    pub ledger_fails: bool,
    /// Links taken down: their inputs freeze at the last value, their outputs are not
    /// delivered, and the image reports the link lost (what a field bus master does).
    pub down: Down,
    /// Records every scan, as `--record` does (see [`Lockstep::record_to`]).
    trace: Option<Recorder>,
    last_traced: Option<(InputImage, OutputImage)>,
}

/// A trace sink (which need not be `Debug`).
struct Recorder(Box<dyn TraceSink>);

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Recorder")
    }
}

/// Which device links are down in a [`Lockstep`] run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Down {
    pub reader: bool,
    pub servo: bool,
    pub dio: bool,
}

impl Lockstep {
    /// Builds a lockstep station from a loaded configuration.
    pub fn new(loaded: &crate::config::Loaded) -> Result<Self, crate::Error> {
        Self::with_policy(loaded, Box::new(FixedRation), Box::new(NullStore), 1)
    }

    /// Builds one with a given ration policy, store (`NullStore` keeps nothing) and first
    /// feed id.
    pub fn with_policy(
        loaded: &crate::config::Loaded,
        rations: Box<dyn RationPolicy>,
        store: Box<dyn FeedStore>,
        first_feed_id: u64,
    ) -> Result<Self, crate::Error> {
        // The simulated plant answers here whatever `station.io` says: its load cell is the
        // one there is (a bus file's `[bus.scale]` is not asked; a bench on such a file
        // without the plant's cell raised ScaleLost and fed nothing).
        let mut cfg = loaded.program();
        cfg.load_cell = loaded.config.plant.load_cell;
        let program = Program::new(cfg, &loaded.rates, rations, first_feed_id)?;
        let plant = loaded.build_plant()?;
        Ok(Lockstep {
            program,
            plant,
            inputs: InputImage::default(),
            outputs: OutputImage::default(),
            t_ms: 0.0,
            wall0_ms: 1_765_584_000_000, // 2025-12-13T00:00:00Z: a fixed, documented epoch
            period_ms: loaded.config.station.scan_period_ms,
            io: ScanIo::default(),
            store,
            events: Vec::new(),
            commands: Vec::new(),
            results: Vec::new(),
            pending: Vec::new(),
            ledger_fails: false,
            down: Down::default(),
            trace: None,
            last_traced: None,
        })
    }

    /// Records every scan from now on into `sink`, the way the scan thread's trace hook
    /// does (a scan is a change when the image differs from the last one recorded or the
    /// program received acknowledgements or commands).
    pub fn record_to(&mut self, sink: Box<dyn TraceSink>) {
        self.trace = Some(Recorder(sink));
        self.last_traced = None;
    }

    /// Stops recording and hands the sink back (dropping a `TraceWriter` finishes its file).
    pub fn stop_recording(&mut self) -> Option<Box<dyn TraceSink>> {
        self.trace.take().map(|r| r.0)
    }

    /// Queues a command for the next scan (as the HMI would).
    pub fn command(&mut self, c: Command) {
        self.pending.push(c);
    }

    /// One period: plant physics, inputs, scan, outputs, ledger.
    pub fn step(&mut self) {
        self.plant.step(self.period_ms / 1000.0);
        self.t_ms += self.period_ms;
        let last = self.inputs.clone();
        self.plant.read_inputs(&mut self.inputs);
        if self.down.reader {
            self.inputs.tag = last.tag;
            self.inputs.links.reader = false;
        }
        if self.down.servo {
            self.inputs.servo = last.servo;
            self.inputs.links.servo = false;
        }
        if self.down.dio {
            self.inputs.di = last.di;
            self.inputs.links.dio = false;
        }
        self.scan_with_current_inputs();
        if !self.down.dio {
            for &s in plc::image::DigitalOutput::ALL {
                self.plant.set_digital_output(s, self.outputs.get(s));
            }
        }
        if !self.down.servo {
            self.plant.servo_command(&self.outputs.servo);
        }
    }

    /// Runs a scan on `self.inputs` as they are (replays set them directly).
    pub fn scan_with_current_inputs(&mut self) {
        let tick = Tick {
            mono_ms: self.t_ms,
            wall_ms: self.wall0_ms + self.t_ms as i64,
        };
        self.io.commands.append(&mut self.pending);
        let before = self.outputs.servo;
        let traced_in = self
            .trace
            .as_ref()
            .map(|_| (self.io.acks.clone(), self.io.commands.clone()));
        self.program
            .scan(tick, &self.inputs, &mut self.outputs, &mut self.io);
        if let (Some(sink), Some((acks, commands))) =
            (self.trace.as_mut().map(|r| &mut r.0), traced_in)
        {
            plc::scan::record_scan(
                sink.as_mut(),
                &mut self.last_traced,
                TraceEntry {
                    tick,
                    inputs: &self.inputs,
                    outputs: &self.outputs,
                    acks: &acks,
                    commands: &commands,
                },
            );
        }
        if self.outputs.servo.seq != before.seq {
            self.commands.push(TimedCommand {
                t_ms: self.t_ms,
                command: self.outputs.servo,
            });
        }
        for req in std::mem::take(&mut self.io.requests) {
            let ack = self.write(&req);
            if let LedgerRequest::Result(r) = req {
                self.results.push(r);
            }
            self.io.acks.extend(ack);
        }
        for ev in std::mem::take(&mut self.io.events) {
            let req = LedgerRequest::Event(ev);
            let ack = self.write(&req);
            self.io.acks.extend(ack);
            if let LedgerRequest::Event(ev) = req {
                self.events.push(ev);
            }
        }
    }

    /// Writes a request the way the ledger writer thread would (or fails it, when
    /// `ledger_fails` is set) and returns the ack.
    fn write(&mut self, req: &LedgerRequest) -> Option<LedgerAck> {
        if self.ledger_fails {
            return Some(LedgerAck::Failed {
                feed_id: req.feed_id(),
                reason: "simulated ledger failure".into(),
            });
        }
        plc::ledger::apply(self.store.as_mut(), req)
    }

    /// Runs for `seconds` of virtual time.
    pub fn run_for(&mut self, seconds: f64) {
        let n = (seconds * 1000.0 / self.period_ms).round() as u64;
        for _ in 0..n {
            self.step();
        }
    }

    /// Runs until `cond` holds or `max_s` of virtual time passes; true if it held.
    pub fn run_until(&mut self, max_s: f64, mut cond: impl FnMut(&Lockstep) -> bool) -> bool {
        let end = self.t_ms + max_s * 1000.0;
        while self.t_ms < end {
            self.step();
            if cond(self) {
                return true;
            }
        }
        false
    }

    /// The program's state name.
    pub fn state(&self) -> &'static str {
        self.program.state().name()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_relative_plant_rates_file_is_next_to_the_station_file() {
        let dir = tempfile::tempdir().unwrap();
        let name = "plant-rates-next-to-station.toml";
        let paper =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rates-paper.toml");
        std::fs::copy(&paper, dir.path().join(name)).unwrap();
        let text = crate::config::SIM_TOML.replace(
            "\n[plant]\n",
            &format!("\n[plant]\nrates_file = \"{name}\"\n"),
        );
        assert_ne!(text, crate::config::SIM_TOML);
        let path = dir.path().join("station.toml");
        std::fs::write(&path, text).unwrap();
        // The test runs in the package's directory, which has no such file.
        assert!(!std::path::Path::new(name).exists());
        let loaded = crate::config::load(&path).unwrap();
        assert_eq!(loaded.plant().rates_path(), Some(dir.path().join(name)));
        let mut s = Lockstep::new(&loaded).unwrap();
        s.run_for(0.1);
    }
}
