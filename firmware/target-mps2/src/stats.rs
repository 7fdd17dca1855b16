//! Step-time statistics per kind of tick, in SysTick counts, and their report over the line
//! (`firmware::line::TimingChunk`: a summary, the non-empty histogram chunks, an end mark).

use eigenorbit_firmware::control::Controller;
use eigenorbit_firmware::line::{TICK_KINDS, Tag, TickKind, TimingChunk, TimingSummary};
use eigenorbit_firmware::timing::Histogram;
use eigenorbit_firmware::wire::{Mode, flags};

use crate::line_io::Line;

/// Histograms of step time per [`TickKind`] and of command latency.
#[derive(Debug)]
pub struct Stats {
    steps: [Histogram; TICK_KINDS],
    latency: Histogram,
}

impl Stats {
    /// Empty statistics.
    pub const fn new() -> Stats {
        Stats {
            steps: [const { Histogram::new() }; TICK_KINDS],
            latency: Histogram::new(),
        }
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        for h in &mut self.steps {
            h.clear();
        }
        self.latency.clear();
    }

    /// Records one step of `kind` lasting `counts`.
    pub fn step(&mut self, kind: TickKind, counts: u64) {
        self.steps[kind as usize].record(u32::try_from(counts).unwrap_or(u32::MAX));
    }

    /// Records one command latency.
    pub fn latency(&mut self, counts: u64) {
        self.latency
            .record(u32::try_from(counts).unwrap_or(u32::MAX));
    }

    /// Ticks recorded.
    pub fn ticks(&self) -> u32 {
        self.steps.iter().map(Histogram::count).sum()
    }

    /// The longest latency recorded.
    pub fn latency_max(&self) -> u32 {
        self.latency.max()
    }

    /// Sends `summary`, the histograms, and the end mark.
    pub fn send(&self, summary: &TimingSummary, line: &mut Line) {
        line.send(Tag::Timing, &TimingChunk::Summary(*summary));
        for kind in TickKind::ALL {
            for chunk in self.steps[kind as usize].chunks() {
                line.send(Tag::Timing, &TimingChunk::Steps { kind, chunk });
            }
        }
        for chunk in self.latency.chunks() {
            line.send(Tag::Timing, &TimingChunk::Latency(chunk));
        }
        line.send(Tag::Timing, &TimingChunk::End);
    }
}

/// The kind of the tick the controller just stepped (`switched`: a table was switched in
/// before it).
pub fn kind_of<const N: usize>(ctrl: &Controller<N>, switched: bool) -> TickKind {
    if switched {
        TickKind::Switch
    } else if matches!(ctrl.mode(), Mode::Safe | Mode::Idle) {
        TickKind::Safe
    } else if ctrl.phase().is_some_and(|p| p.global) {
        TickKind::Reacquire
    } else if ctrl.mode() == Mode::Acquire {
        TickKind::Acquire
    } else if ctrl.flags() & flags::BLENDING != 0 {
        TickKind::Blend
    } else {
        TickKind::Tracking
    }
}
