//! Judging networks on held-out starts, the score best-network selection ranks them by.
//!
//! A judgement of the selection starts is a few hundred greedy episodes; run between rounds it
//! stopped training for a third of a run's wall time. [`BackgroundJudge`] plays them instead on
//! threads of idle priority (Linux `SCHED_IDLE`) while the rounds go on, so they take the time
//! the collector waits for the learner and the learner for the merge. When the trainer needs a
//! verdict that is not in yet, its own threads play the episodes left, at normal priority: a
//! busy machine can slow the background down, never stall it. Each episode's result depends
//! only on its world, segment and seed, whoever plays it, and one judgement is in flight at a
//! time, so a seed still gives the same run.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

use policy_core::Network;

use super::metrics::{JudgedWorld, SegmentRate};
use super::trainer::TrainError;
use crate::env::{Env, Segment, Start};
use crate::episodes::{episode_seed, run_episode};
use crate::scenario::Scenario;
use crate::trained::TrainedController;

/// How a network did on held-out starts: the fraction that succeeded in each world's each
/// segment, and from them the worst segment's and the mean.
#[derive(Debug, Clone, PartialEq)]
pub struct Score {
    pub rates: Vec<SegmentRate>,
}

impl Score {
    pub fn worst_segment(&self) -> f32 {
        self.rates.iter().map(|r| r.rate).fold(1.0, f32::min)
    }

    pub fn all_segments(&self) -> f32 {
        self.rates.iter().map(|r| r.rate).sum::<f32>() / self.rates.len().max(1) as f32
    }

    /// The segment the worst rate was measured in (the first of equals).
    pub fn worst(&self) -> Option<&SegmentRate> {
        let worst = self.worst_segment();
        self.rates.iter().find(|r| r.rate == worst)
    }
}

/// The worlds and segments networks are judged in.
#[derive(Debug, Clone)]
pub struct Judge {
    /// The training scenario as written (every range at full width, without the training
    /// margin) and, when it is randomised and the config asks for it, its nominal world.
    worlds: Vec<Scenario>,
    segments: Vec<Segment>,
}

impl Judge {
    /// Judges in `scenario` and, with `nominal` (and a randomised scenario), its nominal world.
    pub fn new(scenario: &Scenario, segments: &[Segment], nominal: bool) -> Result<Self, TrainError> {
        let nominal = (nominal && scenario.randomize.is_some()).then(|| scenario.nominal());
        let worlds: Vec<Scenario> = std::iter::once(scenario.clone()).chain(nominal).collect();
        for world in &worlds {
            Env::new(world.clone())?;
        }
        Ok(Self { worlds, segments: segments.to_vec() })
    }

    /// What the `world`-th world of the judgement is.
    fn world_kind(&self, world: usize) -> JudgedWorld {
        if world == 0 { JudgedWorld::Training } else { JudgedWorld::Nominal }
    }

    /// Greedy episodes of the policy file `weights` on `starts_per_segment` held-out starts per
    /// segment from base seed `seed`, played on the calling thread and rayon's pool.
    pub fn score(&self, weights: &[u8], starts_per_segment: u32, seed: u64) -> Result<Score, TrainError> {
        let judgement = Judgement::new(self.clone(), weights.to_vec(), starts_per_segment, seed)?;
        Ok(judgement.finish_here())
    }
}

/// One judgement's episodes, shared by whoever plays them.
struct Judgement {
    judge: Judge,
    weights: Vec<u8>,
    seed: u64,
    starts_per_segment: u32,
    /// (world, segment, episode) in score order.
    jobs: Vec<(usize, Segment, u32)>,
    /// The next job nobody has claimed.
    next: AtomicUsize,
    /// Per job: whether the episode succeeded, once played.
    succeeded: Vec<OnceLock<bool>>,
}

impl Judgement {
    fn new(judge: Judge, weights: Vec<u8>, starts_per_segment: u32, seed: u64) -> Result<Self, TrainError> {
        TrainedController::new(Network::from_bytes(&weights).map_err(TrainError::Export)?).map_err(TrainError::Export)?;
        let jobs: Vec<_> = (0..judge.worlds.len())
            .flat_map(|world| judge.segments.iter().flat_map(move |&segment| (0..starts_per_segment).map(move |episode| (world, segment, episode))))
            .collect();
        let succeeded = jobs.iter().map(|_| OnceLock::new()).collect();
        Ok(Self { judge, weights, seed, starts_per_segment, jobs, next: AtomicUsize::new(0), succeeded })
    }

    fn done(&self) -> bool {
        self.succeeded.iter().all(|s| s.get().is_some())
    }

    /// Plays the unclaimed jobs until there are none; with `sweep`, then also every job not
    /// finished yet (claimed by a thread that may be slow to finish it: same result).
    fn play(&self, sweep: bool) {
        let network = Network::from_bytes(&self.weights).expect("validated in Judgement::new");
        let mut envs: Vec<Option<Env>> = self.judge.worlds.iter().map(|_| None).collect();
        let mut play_job = |i: usize| {
            let (world, segment, episode) = self.jobs[i];
            let scenario = &self.judge.worlds[world];
            let env = envs[world].get_or_insert_with(|| Env::new(scenario.clone()).expect("validated in Judge::new"));
            let mut controller = TrainedController::new(network.clone()).expect("validated in Judgement::new");
            let outcome = run_episode(env, &mut controller, segment, episode_seed(self.seed, segment, episode), Start::Segment(segment));
            // On randomised worlds reaching the goal counts, on the nominal one going over too:
            // what issue 13's targets count.
            let must_go_over = scenario.randomize.is_none();
            let _ = self.succeeded[i].set(outcome.reached_goal() && (outcome.went_over || !must_go_over));
        };
        loop {
            let i = self.next.fetch_add(1, Ordering::Relaxed);
            if i >= self.jobs.len() {
                break;
            }
            play_job(i);
        }
        if sweep {
            (0..self.jobs.len()).filter(|&i| self.succeeded[i].get().is_none()).for_each(play_job);
        }
    }

    /// Plays what is left on the calling thread and every thread of rayon's pool; the score.
    fn finish_here(&self) -> Score {
        if !self.done() {
            rayon::broadcast(|_| self.play(true));
        }
        self.score()
    }

    fn score(&self) -> Score {
        let per_rate = self.starts_per_segment.max(1) as usize;
        let rates = self
            .succeeded
            .chunks(per_rate)
            .zip(self.jobs.chunks(per_rate))
            .map(|(chunk, jobs)| {
                let (world, segment, _) = jobs[0];
                let rate = chunk.iter().filter(|s| *s.get().expect("every job played")).count() as f32 / self.starts_per_segment as f32;
                SegmentRate { world: self.judge.world_kind(world), segment, rate }
            })
            .collect();
        Score { rates }
    }
}

/// A [`Judge`] playing on its own pool of idle-priority threads, one judgement at a time.
pub struct BackgroundJudge {
    judge: Judge,
    pool: rayon::ThreadPool,
    pending: Option<Arc<Judgement>>,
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
        Self { judge, pool, pending: None }
    }

    pub fn judge(&self) -> &Judge {
        &self.judge
    }

    /// Starts judging `weights` in the background; the judgement before must have been read.
    pub fn start(&mut self, weights: Vec<u8>, starts_per_segment: u32, seed: u64) -> Result<(), TrainError> {
        assert!(self.pending.is_none(), "one judgement at a time: read the verdict before starting another");
        let judgement = Arc::new(Judgement::new(self.judge.clone(), weights, starts_per_segment, seed)?);
        for _ in 0..self.pool.current_num_threads() {
            let judgement = Arc::clone(&judgement);
            self.pool.spawn(move || judgement.play(false));
        }
        self.pending = Some(judgement);
        Ok(())
    }

    /// The verdict of the judgement in flight: `None` when there is none or, unless `finish`,
    /// when it is not done yet; with `finish`, the calling thread and rayon's pool play what is
    /// left.
    pub fn verdict(&mut self, finish: bool) -> Option<Score> {
        let judgement = self.pending.as_ref()?;
        let score = if finish {
            judgement.finish_here()
        } else if judgement.done() {
            judgement.score()
        } else {
            return None;
        };
        self.pending = None;
        Some(score)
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
    use crate::controller::Controller;
    use crate::episodes::run_episodes;

    fn judge() -> Judge {
        Judge::new(&Scenario::randomized(), &[Segment::D1, Segment::D3], true).unwrap()
    }

    fn shipped() -> Vec<u8> {
        std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/policies/default.postcard")).unwrap()
    }

    /// What selection counts, computed the plain way: `run_episodes` per world.
    fn plain_score(weights: &[u8], starts: u32, seed: u64) -> Score {
        let network = Network::from_bytes(weights).unwrap();
        let factory = |_: Segment, _: u64| -> Box<dyn Controller + '_> { Box::new(TrainedController::new(network.clone()).unwrap()) };
        let randomized = Scenario::randomized();
        let mut rates = Vec::new();
        for (world, kind, must_go_over) in [(randomized.clone(), JudgedWorld::Training, false), (randomized.nominal(), JudgedWorld::Nominal, true)] {
            let outcomes = run_episodes(&world, &[Segment::D1, Segment::D3], starts, seed, &factory).unwrap();
            for segment in [Segment::D1, Segment::D3] {
                let ok = outcomes.iter().filter(|o| o.segment == segment && o.reached_goal() && (o.went_over || !must_go_over)).count();
                rates.push(SegmentRate { world: kind, segment, rate: ok as f32 / starts as f32 });
            }
        }
        Score { rates }
    }

    #[test]
    fn every_way_of_playing_a_judgement_gives_the_same_score() {
        let weights = shipped();
        let expected = plain_score(&weights, 4, 11);
        assert_eq!(judge().score(&weights, 4, 11).unwrap(), expected, "played here");
        let mut background = BackgroundJudge::new(judge());
        assert!(background.verdict(true).is_none(), "nothing asked, nothing to read");
        // Read at once: the trainer's threads finish what the background has not.
        background.start(weights.clone(), 4, 11).unwrap();
        assert_eq!(background.verdict(true), Some(expected.clone()));
        assert!(background.verdict(true).is_none(), "a verdict is read once");
        // Left to the background until it is done.
        background.start(weights.clone(), 4, 11).unwrap();
        let score = loop {
            if let Some(score) = background.verdict(false) {
                break score;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        assert_eq!(score, expected);
    }

    /// Idle-priority threads get almost nothing while normal ones keep every core busy: the
    /// verdict must not wait for them.
    #[test]
    fn a_verdict_comes_while_other_threads_keep_every_core_busy() {
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let spinners: Vec<_> = (0..rayon::current_num_threads() + 1)
            .map(|_| {
                let stop = Arc::clone(&stop);
                std::thread::spawn(move || while !stop.load(Ordering::Relaxed) { std::hint::spin_loop() })
            })
            .collect();
        let (sender, receiver) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut background = BackgroundJudge::new(judge());
            background.start(shipped(), 2, 5).unwrap();
            let _ = sender.send(background.verdict(true));
        });
        // A few seconds at most when the trainer's threads play; hours if they waited.
        let verdict = receiver.recv_timeout(std::time::Duration::from_secs(120));
        stop.store(true, Ordering::Relaxed);
        spinners.into_iter().for_each(|s| s.join().unwrap());
        assert_eq!(verdict.expect("the verdict came in time"), Some(plain_score(&shipped(), 2, 5)));
    }

    #[test]
    fn a_file_that_is_not_a_policy_is_refused_before_any_episode() {
        let mut background = BackgroundJudge::new(judge());
        assert!(matches!(background.start(b"not a policy".to_vec(), 3, 11), Err(TrainError::Export(_))));
        assert!(background.verdict(true).is_none(), "nothing was started");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn the_background_threads_run_at_idle_priority() {
        let background = BackgroundJudge::new(judge());
        // SAFETY: queries the calling thread's policy.
        let policy = background.pool.install(|| unsafe { libc::sched_getscheduler(0) });
        assert_eq!(policy, libc::SCHED_IDLE);
    }
}
