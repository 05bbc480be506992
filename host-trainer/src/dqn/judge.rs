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
//!
//! A judgement with a [`StopRule`] stops once its network cannot rank high enough to matter:
//! a selection that cannot make the finalists, a finalist that cannot win. When it stops is
//! read from the episodes' results in a fixed order, so that is the same on every run too.
//!
//! A judgement can also be played ahead ([`BackgroundJudge::play_ahead`]) in time no selection
//! needs: what it played is [`Played`], and a later judgement of the same network on the same
//! starts ([`Judge::score_from`]) plays only the rest, to the same outcome.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

use policy_core::Network;

use super::metrics::{JudgedWorld, SegmentRate};
use super::trainer::TrainError;
use crate::env::{Env, Segment, Start};
use crate::episodes::{episode_seed, run_episode};
use crate::scenario::{ObservationSource, Scenario};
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
    /// margin) and, when it is randomised and the config asks for it, its nominal world; each
    /// seen through every observation training uses.
    worlds: Vec<(JudgedWorld, Scenario)>,
    segments: Vec<Segment>,
}

impl Judge {
    /// Judges in `scenario` and, with `nominal` (and a randomised scenario), its nominal world,
    /// each through every one of `observations`.
    pub fn new(scenario: &Scenario, segments: &[Segment], nominal: bool, observations: &[ObservationSource]) -> Result<Self, TrainError> {
        let nominal = (nominal && scenario.randomize.is_some()).then(|| (JudgedWorld::Nominal, scenario.nominal()));
        let kinds: Vec<(JudgedWorld, Scenario)> = std::iter::once((JudgedWorld::Training, scenario.clone())).chain(nominal).collect();
        let mut worlds = Vec::new();
        for &observation in observations {
            for (kind, world) in &kinds {
                let world = world.observed_through(observation);
                Env::new(world.clone())?;
                worlds.push((*kind, world));
            }
        }
        Ok(Self { worlds, segments: segments.to_vec() })
    }

    /// One world's one segment per cell, world by world: the order of a score's rates.
    fn cells(&self) -> usize {
        self.worlds.len() * self.segments.len()
    }

    /// (world, segment) of a cell.
    fn cell(&self, cell: usize) -> (usize, Segment) {
        (cell / self.segments.len(), self.segments[cell % self.segments.len()])
    }

    /// A rate of the `world`-th world of the judgement.
    fn rate(&self, world: usize, segment: Segment, rate: f32) -> SegmentRate {
        let (kind, scenario) = &self.worlds[world];
        SegmentRate { world: *kind, observation: scenario.sensors.observation, segment, rate }
    }

    /// Greedy episodes of the policy file `weights` on `starts_per_segment` held-out starts per
    /// segment from base seed `seed`, played on the calling thread and rayon's pool.
    pub fn score(&self, weights: &[u8], starts_per_segment: u32, seed: u64) -> Result<Score, TrainError> {
        match self.score_unless(weights, starts_per_segment, seed, None)? {
            Outcome::Complete(score) => Ok(score),
            Outcome::Hopeless { .. } => unreachable!("a judgement without a stop rule plays every start"),
        }
    }

    /// [`Judge::score`], stopped as `stop` says (without one, every start is played).
    pub fn score_unless(&self, weights: &[u8], starts_per_segment: u32, seed: u64, stop: Option<StopRule>) -> Result<Outcome, TrainError> {
        self.score_from(weights, starts_per_segment, seed, stop, &mut Played::default())
    }

    /// [`Judge::score_unless`], the episodes in `played` (this network's, on these starts) taken
    /// as they went and the ones played here added to it.
    pub fn score_from(&self, weights: &[u8], starts_per_segment: u32, seed: u64, stop: Option<StopRule>, played: &mut Played) -> Result<Outcome, TrainError> {
        let judgement = Judgement::new(self.clone(), weights.to_vec(), starts_per_segment, seed, stop, played)?;
        let outcome = judgement.finish_here();
        *played = judgement.played();
        Ok(outcome)
    }

    /// The outcome [`Judge::score_from`] would give if `played` settles it without another
    /// episode; `None` if it does not.
    pub fn settled(&self, weights: &[u8], starts_per_segment: u32, seed: u64, stop: Option<StopRule>, played: &Played) -> Result<Option<Outcome>, TrainError> {
        let judgement = Judgement::new(self.clone(), weights.to_vec(), starts_per_segment, seed, stop, played)?;
        Ok(judgement.done().then(|| judgement.outcome()))
    }

    /// The cells in the order they are played: worst first by `hardest_first`, a score of the
    /// same cells (another judgement's); without one, in score order.
    fn order(&self, hardest_first: Option<&Score>) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.cells()).collect();
        if let Some(hardest) = hardest_first.filter(|h| h.rates.len() == self.cells()) {
            order.sort_by(|&a, &b| hardest.rates[a].rate.total_cmp(&hardest.rates[b].rate));
        }
        order
    }
}

/// When a judgement stops early: once `hopeless` holds of the best the network can still reach,
/// every start not played counted as a success. `hopeless` must hold of any score below one it
/// holds of (a worse network is no less hopeless); a network it does not hold of at the end is
/// judged on every start. The cells `hardest_first` did worst in are played first, where a
/// hopeless network shows it soonest.
pub struct StopRule {
    pub hardest_first: Option<Score>,
    pub hopeless: Hopeless,
}

/// Whether a score, the best a network can still reach, could not rank high enough to matter.
pub type Hopeless = Box<dyn Fn(&Score) -> bool + Send + Sync>;

impl StopRule {
    pub fn new(hardest_first: Option<Score>, hopeless: impl Fn(&Score) -> bool + Send + Sync + 'static) -> Self {
        Self { hardest_first, hopeless: Box::new(hopeless) }
    }
}

/// How a judgement ended: every start played, or stopped once the network could no longer
/// win (its [`StopRule`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Complete(Score),
    /// After the first `episodes` jobs (in the judgement's fixed order) the best the network
    /// could still reach, every start not played counted as a success, was hopeless.
    Hopeless { best_possible: Score, episodes: u32 },
}

/// Which of a network's episodes on one judgement's starts (its base seed, its number per
/// segment) were played and how they went, cell by cell (a cell's starts in order): kept to
/// finish that judgement later without playing them again. Empty until a judgement fills it;
/// a judgement on other starts ignores it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Played {
    seed: u64,
    succeeded: Vec<Option<bool>>,
}

impl Played {
    /// How many episodes it holds.
    pub fn count(&self) -> usize {
        self.succeeded.iter().flatten().count()
    }
}

/// One judgement's episodes, shared by whoever plays them.
///
/// A cell is one world's one segment, in score order. The jobs play the cells one after the
/// other in `order`, each cell's episodes in turn (the hardest first, with a [`StopRule`]).
struct Judgement {
    judge: Judge,
    weights: Vec<u8>,
    seed: u64,
    starts_per_segment: u32,
    /// The next job nobody has claimed.
    next: AtomicUsize,
    /// Per job: whether the episode succeeded, once played.
    succeeded: Vec<OnceLock<bool>>,
    /// Set once the network is known to be hopeless: nobody claims another job.
    given_up: AtomicBool,
    /// Set when a judgement played ahead gives way to a selection: nobody claims another job.
    stopped: AtomicBool,
    /// The cells in the order they are played.
    order: Vec<usize>,
    hopeless: Option<Hopeless>,
}

impl Judgement {
    /// The judgement of `weights`, the episodes in `played` taken as they went (ignored unless
    /// it is of this judgement's starts).
    fn new(judge: Judge, weights: Vec<u8>, starts_per_segment: u32, seed: u64, stop: Option<StopRule>, played: &Played) -> Result<Self, TrainError> {
        TrainedController::new(Network::from_bytes(&weights).map_err(TrainError::Export)?).map_err(TrainError::Export)?;
        let (hardest_first, hopeless) = stop.map_or((None, None), |s| (s.hardest_first, Some(s.hopeless)));
        let order = judge.order(hardest_first.as_ref());
        let jobs = judge.cells() * starts_per_segment as usize;
        let succeeded = (0..jobs).map(|_| OnceLock::new()).collect();
        let judgement = Self { judge, weights, seed, starts_per_segment, next: AtomicUsize::new(0), succeeded, given_up: AtomicBool::new(false), stopped: AtomicBool::new(false), order, hopeless };
        if played.seed == seed && played.succeeded.len() == jobs {
            for i in 0..jobs {
                if let Some(succeeded) = played.succeeded[judgement.played_index(i)] {
                    let _ = judgement.succeeded[i].set(succeeded);
                }
            }
            judgement.give_up_if_hopeless();
        }
        Ok(judgement)
    }

    /// (cell, world, segment, episode) of job `i`.
    fn job(&self, i: usize) -> (usize, usize, Segment, u32) {
        let starts = self.starts_per_segment as usize;
        let cell = self.order[i / starts];
        let (world, segment) = self.judge.cell(cell);
        (cell, world, segment, (i % starts) as u32)
    }

    /// Where job `i` is kept in [`Played`].
    fn played_index(&self, i: usize) -> usize {
        let (cell, _, _, episode) = self.job(i);
        cell * self.starts_per_segment as usize + episode as usize
    }

    /// The episodes played so far.
    fn played(&self) -> Played {
        let mut played = vec![None; self.succeeded.len()];
        for (i, succeeded) in self.succeeded.iter().enumerate() {
            played[self.played_index(i)] = succeeded.get().copied();
        }
        Played { seed: self.seed, succeeded: played }
    }

    /// Marks the judgement given up if the played prefix shows the network hopeless.
    fn give_up_if_hopeless(&self) {
        if let Some(hopeless) = &self.hopeless {
            if hopeless(&self.best_possible(self.played_prefix())) {
                // Release: whoever sees it also sees the episodes that showed it.
                self.given_up.store(true, Ordering::Release);
            }
        }
    }

    /// Every start played, or the network known hopeless.
    fn done(&self) -> bool {
        self.given_up.load(Ordering::Acquire) || self.succeeded.iter().all(|s| s.get().is_some())
    }

    /// Plays the unclaimed jobs until there are none or the network is hopeless; with `sweep`,
    /// then also every job not finished yet (claimed by a thread that may be slow to finish it:
    /// same result).
    fn play(&self, sweep: bool) {
        let network = Network::from_bytes(&self.weights).expect("validated in Judgement::new");
        let mut envs: Vec<Option<Env>> = self.judge.worlds.iter().map(|_| None).collect();
        let mut play_job = |i: usize| {
            let (_, world, segment, episode) = self.job(i);
            let (_, scenario) = &self.judge.worlds[world];
            let env = envs[world].get_or_insert_with(|| Env::new(scenario.clone()).expect("validated in Judge::new"));
            let mut controller = TrainedController::new(network.clone()).expect("validated in Judgement::new");
            let outcome = run_episode(env, &mut controller, segment, episode_seed(self.seed, segment, episode), Start::Segment(segment));
            // On randomised worlds reaching the goal counts, on the nominal one going over too:
            // what the targets count.
            let must_go_over = scenario.randomize.is_none();
            let _ = self.succeeded[i].set(outcome.reached_goal() && (outcome.went_over || !must_go_over));
            self.give_up_if_hopeless();
        };
        while !self.given_up.load(Ordering::Relaxed) && !self.stopped.load(Ordering::Relaxed) {
            let i = self.next.fetch_add(1, Ordering::Relaxed);
            if i >= self.succeeded.len() {
                break;
            }
            if self.succeeded[i].get().is_none() {
                play_job(i);
            }
        }
        if sweep && !self.given_up.load(Ordering::Relaxed) {
            (0..self.succeeded.len()).filter(|&i| self.succeeded[i].get().is_none()).for_each(play_job);
        }
    }

    /// How many jobs from the first are played, without a gap.
    fn played_prefix(&self) -> usize {
        self.succeeded.iter().take_while(|s| s.get().is_some()).count()
    }

    /// The rates with the first `played` jobs as they went and every other one a success.
    fn best_possible(&self, played: usize) -> Score {
        self.rates(|i| i >= played || *self.succeeded[i].get().expect("a job of the played prefix"))
    }

    /// Each world's each segment's rate, job `i` counted a success if `succeeded(i)`.
    fn rates(&self, succeeded: impl Fn(usize) -> bool) -> Score {
        let mut successes = vec![0u32; self.judge.cells()];
        for i in (0..self.succeeded.len()).filter(|&i| succeeded(i)) {
            successes[self.job(i).0] += 1;
        }
        let rates = successes
            .iter()
            .enumerate()
            .map(|(cell, &n)| {
                let (world, segment) = self.judge.cell(cell);
                self.judge.rate(world, segment, n as f32 / self.starts_per_segment as f32)
            })
            .collect();
        Score { rates }
    }

    /// Plays what is left (until done or hopeless) on the calling thread and every thread of
    /// rayon's pool; the outcome.
    fn finish_here(&self) -> Outcome {
        if !self.done() {
            rayon::broadcast(|_| self.play(true));
        }
        self.outcome()
    }

    /// The outcome of a judgement that is done. The fewest jobs that show a network hopeless
    /// depend only on the episodes' results, so it is the same however the threads went.
    fn outcome(&self) -> Outcome {
        let stopped = self.hopeless.as_ref().and_then(|hopeless| (0..=self.played_prefix()).find(|&played| hopeless(&self.best_possible(played))));
        match stopped {
            Some(played) => Outcome::Hopeless { best_possible: self.best_possible(played), episodes: played as u32 },
            None => Outcome::Complete(self.rates(|i| *self.succeeded[i].get().expect("every job played"))),
        }
    }
}

/// A [`Judge`] playing on its own pool of idle-priority threads, one judgement at a time, and
/// one played ahead in the time that leaves.
pub struct BackgroundJudge {
    judge: Judge,
    pool: rayon::ThreadPool,
    pending: Option<Arc<Judgement>>,
    ahead: Option<Arc<Judgement>>,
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
        Self { judge, pool, pending: None, ahead: None }
    }

    pub fn judge(&self) -> &Judge {
        &self.judge
    }

    /// Starts judging `weights` in the background, stopped as `stop` says; the judgement before
    /// must have been read. A judgement played ahead stops for it.
    pub fn start(&mut self, weights: Vec<u8>, starts_per_segment: u32, seed: u64, stop: Option<StopRule>) -> Result<(), TrainError> {
        assert!(self.pending.is_none(), "one judgement at a time: read the verdict before starting another");
        if let Some(ahead) = &self.ahead {
            ahead.stopped.store(true, Ordering::Relaxed);
        }
        self.pending = Some(self.spawn(weights, starts_per_segment, seed, stop, &Played::default())?);
        Ok(())
    }

    /// Plays the judgement of `weights` ahead (as [`Judge::score_from`] would, from `played`)
    /// once no selection claims the threads, until a selection starts; what it played is read
    /// with [`BackgroundJudge::take_ahead`], which must come first if one was played before.
    pub fn play_ahead(&mut self, weights: Vec<u8>, starts_per_segment: u32, seed: u64, stop: Option<StopRule>, played: &Played) -> Result<(), TrainError> {
        assert!(self.ahead.is_none(), "one judgement ahead at a time: take it before playing another");
        self.ahead = Some(self.spawn(weights, starts_per_segment, seed, stop, played)?);
        Ok(())
    }

    /// Whether a judgement played ahead is still going: not done, not stopped for a selection.
    pub fn playing_ahead(&self) -> bool {
        self.ahead.as_ref().is_some_and(|a| !a.done() && !a.stopped.load(Ordering::Relaxed))
    }

    /// Stops the judgement played ahead and gives what it played (an episode a thread is still
    /// on is left out).
    pub fn take_ahead(&mut self) -> Option<Played> {
        let ahead = self.ahead.take()?;
        ahead.stopped.store(true, Ordering::Relaxed);
        Some(ahead.played())
    }

    /// A judgement with a task on each of the pool's threads, queued behind the ones before.
    fn spawn(&self, weights: Vec<u8>, starts_per_segment: u32, seed: u64, stop: Option<StopRule>, played: &Played) -> Result<Arc<Judgement>, TrainError> {
        let judgement = Arc::new(Judgement::new(self.judge.clone(), weights, starts_per_segment, seed, stop, played)?);
        for _ in 0..self.pool.current_num_threads() {
            let judgement = Arc::clone(&judgement);
            self.pool.spawn(move || judgement.play(false));
        }
        Ok(judgement)
    }

    /// The verdict of the judgement in flight: `None` when there is none or, unless `finish`,
    /// when it is not done yet; with `finish`, the calling thread and rayon's pool play what is
    /// left.
    pub fn verdict(&mut self, finish: bool) -> Option<Outcome> {
        let judgement = self.pending.as_ref()?;
        let outcome = if finish {
            judgement.finish_here()
        } else if judgement.done() {
            judgement.outcome()
        } else {
            return None;
        };
        self.pending = None;
        Some(outcome)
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
        Judge::new(&Scenario::randomized(), &[Segment::D1, Segment::D3], true, &[ObservationSource::True]).unwrap()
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
                rates.push(SegmentRate { world: kind, observation: ObservationSource::True, segment, rate: ok as f32 / starts as f32 });
            }
        }
        Score { rates }
    }

    #[test]
    fn each_observation_is_judged_in_each_world() {
        use ObservationSource::{Estimated, True};
        let both = Judge::new(&Scenario::randomized(), &[Segment::D1, Segment::D3], true, &[True, Estimated]).unwrap();
        let rates = both.score(&shipped(), 2, 11).unwrap().rates;
        let cells: Vec<_> = rates.iter().map(|r| (r.world, r.observation, r.segment)).collect();
        let expected: Vec<_> = [True, Estimated]
            .into_iter()
            .flat_map(|o| [JudgedWorld::Training, JudgedWorld::Nominal].into_iter().flat_map(move |w| [Segment::D1, Segment::D3].map(|s| (w, o, s))))
            .collect();
        assert_eq!(cells, expected);
        assert_eq!(rates[..4], judge().score(&shipped(), 2, 11).unwrap().rates[..], "the true state's cells as judged alone");
    }

    #[test]
    fn every_way_of_playing_a_judgement_gives_the_same_score() {
        let weights = shipped();
        let expected = plain_score(&weights, 4, 11);
        assert_eq!(judge().score(&weights, 4, 11).unwrap(), expected, "played here");
        let mut background = BackgroundJudge::new(judge());
        assert!(background.verdict(true).is_none(), "nothing asked, nothing to read");
        // Read at once: the trainer's threads finish what the background has not.
        background.start(weights.clone(), 4, 11, None).unwrap();
        assert_eq!(background.verdict(true), Some(Outcome::Complete(expected.clone())));
        assert!(background.verdict(true).is_none(), "a verdict is read once");
        // Left to the background until it is done.
        background.start(weights.clone(), 4, 11, None).unwrap();
        assert_eq!(wait_for_verdict(&mut background), Outcome::Complete(expected));
    }

    /// The verdict of a judgement left to the background until it is done.
    fn wait_for_verdict(background: &mut BackgroundJudge) -> Outcome {
        loop {
            if let Some(outcome) = background.verdict(false) {
                return outcome;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// A judgement stopped once hopeless ends the same way however its threads went, after the
    /// fewest episodes that show it, with figures no lower than the full judgement's; a network
    /// that is not hopeless is judged on every start.
    #[test]
    fn a_hopeless_network_stops_after_the_fewest_episodes_that_show_it() {
        let weights = shipped();
        let full = plain_score(&weights, 6, 11);
        let never = || Some(StopRule::new(None, |_| false));
        assert_eq!(judge().score_unless(&weights, 6, 11, never()).unwrap(), Outcome::Complete(full.clone()));
        // Hopeless below a mean the full judgement does not reach but a perfect one does: it
        // stops once a failure shows, at the latest at the last episode.
        assert!(full.all_segments() < 1.0, "a start fails, so there is a bar between the full score and a perfect one");
        let bar = (full.all_segments() + 1.0) / 2.0;
        let hopeless = move |s: &Score| s.all_segments() < bar;
        let below_bar = |hardest_first: Option<&Score>| Some(StopRule::new(hardest_first.cloned(), hopeless));
        let judgement = Judgement::new(judge(), weights.clone(), 6, 11, below_bar(None), &Played::default()).unwrap();
        let Outcome::Hopeless { best_possible, episodes } = judgement.finish_here() else { panic!("the bar is above the full score") };
        assert!(hopeless(&best_possible) && !hopeless(&judgement.best_possible(episodes as usize - 1)), "stopped after the fewest episodes");
        assert!(episodes < 24, "stopped early: {episodes} of 24 episodes");
        // Worst cell first (training D3, where a start fails): hopeless within its 6 episodes.
        let Outcome::Hopeless { episodes: worst_first, .. } = judge().score_unless(&weights, 6, 11, below_bar(Some(&full))).unwrap() else { panic!("hopeless in any order") };
        assert!(worst_first <= 6, "{worst_first} episodes with the worst cell first");
        for (possible, actual) in best_possible.rates.iter().zip(&full.rates) {
            assert_eq!((possible.world, possible.segment), (actual.world, actual.segment));
            assert!(possible.rate >= actual.rate, "{possible} is the best that was still possible, {actual} what came");
        }
        let again = judge().score_unless(&weights, 6, 11, below_bar(None)).unwrap();
        assert_eq!(again, Outcome::Hopeless { best_possible: best_possible.clone(), episodes }, "the same outcome again");
        // In the background, read when done or finished here: the same outcome.
        let mut background = BackgroundJudge::new(judge());
        background.start(weights.clone(), 6, 11, below_bar(None)).unwrap();
        assert_eq!(wait_for_verdict(&mut background), Outcome::Hopeless { best_possible: best_possible.clone(), episodes });
        background.start(weights.clone(), 6, 11, below_bar(None)).unwrap();
        assert_eq!(background.verdict(true), Some(Outcome::Hopeless { best_possible, episodes }));
    }

    /// A judgement finished from what was played of it before, here or ahead in the background
    /// (whole, or stopped for a selection), comes to the outcome of one played in one go.
    #[test]
    fn a_judgement_played_ahead_is_finished_to_the_same_outcome() {
        let weights = shipped();
        let full = plain_score(&weights, 6, 11);
        let complete = Outcome::Complete(full.clone());
        let bar = (full.all_segments() + 1.0) / 2.0;
        let below_bar = || Some(StopRule::new(None, move |s: &Score| s.all_segments() < bar));
        // Played up to where a stop rule gave up, then finished without one.
        let mut played = Played::default();
        let Outcome::Hopeless { episodes, .. } = judge().score_from(&weights, 6, 11, below_bar(), &mut played).unwrap() else { panic!("the bar is above the full score") };
        assert!(played.count() >= episodes as usize, "what was played is kept: {} of the {episodes} that showed it", played.count());
        assert_eq!(judge().settled(&weights, 6, 11, None, &played).unwrap(), None, "a part does not settle a full judgement");
        assert!(matches!(judge().settled(&weights, 6, 11, below_bar(), &played).unwrap(), Some(Outcome::Hopeless { episodes: e, .. }) if e == episodes));
        assert_eq!(judge().score_from(&weights, 6, 11, None, &mut played.clone()).unwrap(), complete);
        assert_eq!(judge().settled(&weights, 6, 12, below_bar(), &played).unwrap(), None, "another seed's starts take nothing from it");
        // Ahead in the background, to the end: settled without another episode.
        let mut background = BackgroundJudge::new(judge());
        background.play_ahead(weights.clone(), 6, 11, None, &played).unwrap();
        while background.playing_ahead() {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let ahead = background.take_ahead().expect("a judgement was played ahead");
        assert_eq!(ahead.count(), 24);
        assert_eq!(judge().settled(&weights, 6, 11, None, &ahead).unwrap(), Some(complete.clone()));
        assert!(background.take_ahead().is_none(), "taken once");
        // Stopped for a selection, which comes first: finished here to the same outcome.
        background.play_ahead(weights.clone(), 6, 11, None, &Played::default()).unwrap();
        background.start(weights.clone(), 4, 11, None).unwrap();
        assert!(!background.playing_ahead(), "a selection stops the judgement played ahead");
        assert_eq!(wait_for_verdict(&mut background), Outcome::Complete(plain_score(&weights, 4, 11)));
        let mut stopped = background.take_ahead().expect("a judgement was played ahead");
        assert!(stopped.count() < 24);
        assert_eq!(judge().score_from(&weights, 6, 11, None, &mut stopped).unwrap(), complete);
        assert_eq!(stopped.count(), 24, "and now holds every episode");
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
            background.start(shipped(), 2, 5, None).unwrap();
            let _ = sender.send(background.verdict(true));
        });
        // A few seconds at most when the trainer's threads play; hours if they waited.
        let verdict = receiver.recv_timeout(std::time::Duration::from_secs(120));
        stop.store(true, Ordering::Relaxed);
        spinners.into_iter().for_each(|s| s.join().unwrap());
        assert_eq!(verdict.expect("the verdict came in time"), Some(Outcome::Complete(plain_score(&shipped(), 2, 5))));
    }

    #[test]
    fn a_file_that_is_not_a_policy_is_refused_before_any_episode() {
        let mut background = BackgroundJudge::new(judge());
        assert!(matches!(background.start(b"not a policy".to_vec(), 3, 11, None), Err(TrainError::Export(_))));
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
