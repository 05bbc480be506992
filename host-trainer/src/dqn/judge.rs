//! Judging networks on held-out starts, the score best-network selection ranks them by.
//!
//! A judgement of the selection starts is a few hundred greedy episodes; run between rounds it
//! stopped training for a third of a run's wall time. [`BackgroundJudge`] runs it instead on
//! threads of idle priority (Linux `SCHED_IDLE`) while the rounds go on, so it takes the time the
//! collector waits for the learner and the learner for the merge, and the trainer reads the
//! verdict at the first round that finds it done. One judgement is in flight at a time and
//! verdicts are read in the order they were asked for, so a seed still gives the same run.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, TryRecvError, channel};

use policy_core::Network;

use super::trainer::TrainError;
use crate::controller::Controller;
use crate::env::Segment;
use crate::episodes::run_episodes;
use crate::scenario::Scenario;
use crate::trained::TrainedController;

/// How a network did on held-out starts: the fraction that succeeded in its worst segment, and
/// over all segments.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    pub worst_segment: f32,
    pub all_segments: f32,
}

/// The worlds and segments networks are judged in.
#[derive(Debug, Clone)]
pub struct Judge {
    /// The training scenario, every range at full width.
    pub scenario: Scenario,
    pub segments: Vec<Segment>,
    /// Also judge on the scenario's nominal world (when it is randomised).
    pub nominal: bool,
}

impl Judge {
    /// Greedy episodes of the policy file `weights` on `starts_per_segment` held-out starts per
    /// segment from base seed `seed`, in the scenario and, with `nominal`, in its nominal world:
    /// each segment of each world scores the fraction that reached the goal (on the nominal world,
    /// by going over: what issue 13's targets count there).
    pub fn score(&self, weights: &[u8], starts_per_segment: u32, seed: u64) -> Result<Score, TrainError> {
        let network = Network::from_bytes(weights).map_err(TrainError::Export)?;
        TrainedController::new(network.clone()).map_err(TrainError::Export)?;
        let factory =
            |_: Segment, _: u64| -> Box<dyn Controller + '_> { Box::new(TrainedController::new(network.clone()).expect("validated just above")) };
        let nominal = (self.nominal && self.scenario.randomize.is_some()).then(|| self.scenario.nominal());
        let mut rates = Vec::new();
        for world in std::iter::once(&self.scenario).chain(nominal.as_ref()) {
            let must_go_over = world.randomize.is_none();
            let outcomes = run_episodes(world, &self.segments, starts_per_segment, seed, &factory)?;
            rates.extend(self.segments.iter().map(|&segment| {
                let succeeded = outcomes.iter().filter(|o| o.segment == segment && o.reached_goal() && (o.went_over || !must_go_over)).count();
                succeeded as f32 / starts_per_segment as f32
            }));
        }
        Ok(Score { worst_segment: rates.iter().copied().fold(1.0, f32::min), all_segments: rates.iter().sum::<f32>() / rates.len().max(1) as f32 })
    }
}

/// A [`Judge`] on its own pool of idle-priority threads, one judgement at a time.
pub struct BackgroundJudge {
    judge: Arc<Judge>,
    pool: rayon::ThreadPool,
    pending: Option<Receiver<Result<Score, TrainError>>>,
}

impl BackgroundJudge {
    /// A pool of one idle-priority thread per core.
    pub fn new(judge: Judge) -> Self {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(rayon::current_num_threads())
            .thread_name(|i| format!("judge-{i}"))
            .start_handler(|_| lower_to_idle_priority())
            .build()
            .expect("a thread pool of the machine's size can be built");
        Self { judge: Arc::new(judge), pool, pending: None }
    }

    pub fn judge(&self) -> &Judge {
        &self.judge
    }

    /// Starts judging `weights`; the judgement before must have been read.
    pub fn start(&mut self, weights: Vec<u8>, starts_per_segment: u32, seed: u64) {
        assert!(self.pending.is_none(), "one judgement at a time: read the verdict before starting another");
        let (sender, receiver) = channel();
        let judge = Arc::clone(&self.judge);
        // A dropped receiver (the trainer stopped) just discards the verdict.
        self.pool.spawn(move || drop(sender.send(judge.score(&weights, starts_per_segment, seed))));
        self.pending = Some(receiver);
    }

    /// The verdict of the judgement in flight: `None` when there is none, or, unless `wait`,
    /// when it is not done yet.
    pub fn verdict(&mut self, wait: bool) -> Option<Result<Score, TrainError>> {
        let receiver = self.pending.as_ref()?;
        let result = if wait {
            receiver.recv().map_err(|_| TryRecvError::Disconnected)
        } else {
            match receiver.try_recv() {
                Err(TryRecvError::Empty) => return None,
                other => other,
            }
        };
        self.pending = None;
        Some(result.unwrap_or_else(|_| panic!("a judge thread panicked")))
    }
}

/// The calling thread runs only when a core would otherwise idle (Linux `SCHED_IDLE`).
/// Elsewhere, or if refused, it keeps its priority: training is slower, its results the same.
fn lower_to_idle_priority() {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: a plain system call on the calling thread (pid 0) with a valid parameter.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn judge() -> Judge {
        Judge { scenario: Scenario::randomized(), segments: vec![Segment::D1, Segment::D3], nominal: true }
    }

    #[test]
    fn a_background_verdict_is_the_score_judged_in_the_foreground() {
        let weights = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/policies/default.postcard")).unwrap();
        let foreground = judge().score(&weights, 3, 11).unwrap();
        let mut background = BackgroundJudge::new(judge());
        assert!(background.verdict(false).is_none(), "nothing asked, nothing to read");
        background.start(weights.clone(), 3, 11);
        assert_eq!(background.verdict(true).unwrap().unwrap(), foreground);
        assert!(background.verdict(true).is_none(), "a verdict is read once");
        background.start(b"not a policy".to_vec(), 3, 11);
        assert!(matches!(background.verdict(true), Some(Err(TrainError::Export(_)))), "a bad file is an error, not a score");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn the_judge_threads_run_at_idle_priority() {
        let background = BackgroundJudge::new(judge());
        // SAFETY: queries the calling thread's policy.
        let policy = background.pool.install(|| unsafe { libc::sched_getscheduler(0) });
        assert_eq!(policy, libc::SCHED_IDLE);
    }
}
