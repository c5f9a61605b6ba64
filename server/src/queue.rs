//! The batching queue of one model, and the thread that owns the model.
//!
//! A request takes a permit from the model's semaphore (none left: rejected at once with
//! [`PlanError::Overloaded`]), gets its own oneshot, and is appended to the queue. The model
//! thread takes what queued while it was busy (or blocks for the first entry), then packs more
//! (optionally waiting up to `max_wait` for more, and up to `fill_wait` while the batch is
//! smaller than the callers expected back: those queued when it began plus the batch before
//! it) up to `max_batch` entries; entries whose caller has gone or whose deadline passed are
//! dropped and counted before inference. The batch runs as one
//! `Planner::plan` call; requests with different overrides (steps, guidance, sampler, warm
//! start) share the call and the model groups them internally (`offdyn_planner::sampler`), so
//! nothing is sequenced here and one batch may mix options.
//!
//! A failing or panicking batch is retried one request at a time, so one bad request fails
//! alone and never poisons the others; the thread keeps serving after a panic.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::sync::mpsc::{self, RecvTimeoutError, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use offdyn_planner::Backend;
use offdyn_planner::{
    ModelError, ModelInfo, Plan, PlanJob, PlanOptions, PlanRequest, Planner, TARGET_CONTEXT,
    WarmStart,
};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, oneshot};

use crate::config::BatchConfig;
use crate::error::{PlanError, ServerError};
use crate::metrics::Metrics;

/// A successful plan and how it was produced.
#[derive(Debug, Clone)]
pub struct Planned {
    /// The plan.
    pub plan: Plan,
    /// Requests in the batch it ran in.
    pub batch_size: usize,
    /// Time from queueing to the start of its batch.
    pub queue_time: Duration,
    /// Duration of the batch's `Planner::plan` call.
    pub inference_time: Duration,
}

/// What a caller receives from the model thread.
pub type Reply = Result<Planned, PlanError>;

/// One queued request.
struct Entry {
    job: PlanJob,
    reply: oneshot::Sender<Reply>,
    enqueued: Instant,
    deadline: Option<Instant>,
    /// Held until the entry is answered or dropped.
    _permit: OwnedSemaphorePermit,
}

impl Entry {
    /// Release the permit, then answer: a caller that sends its next request the moment it
    /// has this answer must find the permit free.
    fn answer(self, reply: Reply) {
        let Entry {
            reply: tx, _permit, ..
        } = self;
        drop(_permit);
        let _ = tx.send(reply);
    }
}

/// The queue of one model and the handle of the thread that owns it.
pub struct ModelQueue {
    info: ModelInfo,
    max_batch: usize,
    reply_spin: Duration,
    capacity: usize,
    permits: Arc<Semaphore>,
    sender: Mutex<Option<mpsc::Sender<Entry>>>,
    thread: Mutex<Option<JoinHandle<()>>>,
    metrics: Metrics,
}

impl ModelQueue {
    /// Start the thread for the bundle at `dir`: it loads the model, runs one warm-up plan and
    /// only then returns. A missing, corrupt or mis-shaped bundle, or a failed warm-up, is an
    /// error naming the model and directory. Diffusion planners run on `backend`.
    pub fn start(
        name: &str,
        dir: &Path,
        backend: Backend,
        batch: BatchConfig,
        capacity: usize,
        metrics: Metrics,
    ) -> Result<Self, ServerError> {
        let model_err = |message: String| ServerError::Model {
            name: name.to_string(),
            dir: dir.to_path_buf(),
            message,
        };
        if !dir.is_dir() {
            return Err(model_err("bundle directory does not exist".into()));
        }
        let (tx, rx) = mpsc::channel::<Entry>();
        let (ready_tx, ready_rx) = mpsc::channel::<Result<ModelInfo, String>>();
        let thread_name = format!("model-{name}");
        let (name_owned, dir_owned, thread_metrics) =
            (name.to_string(), dir.to_path_buf(), metrics.clone());
        let thread = std::thread::Builder::new()
            .name(thread_name)
            .spawn(move || {
                let loaded =
                    catch_unwind(AssertUnwindSafe(|| load(&dir_owned, &name_owned, backend)));
                let mut planner = match loaded {
                    Ok(Ok(p)) => p,
                    Ok(Err(e)) => {
                        let _ = ready_tx.send(Err(format!("cannot load bundle: {e}")));
                        return;
                    }
                    Err(panic) => {
                        let _ = ready_tx.send(Err(format!(
                            "loading the bundle panicked: {}",
                            panic_message(&panic)
                        )));
                        return;
                    }
                };
                if let Err(e) = warm_up(planner.as_mut()) {
                    let _ = ready_tx.send(Err(format!("warm-up plan failed: {e}")));
                    return;
                }
                let info = planner.info().clone();
                if ready_tx.send(Ok(info.clone())).is_err() {
                    return;
                }
                ModelThread {
                    planner,
                    rx,
                    batch,
                    metrics: thread_metrics,
                    model: info.name,
                }
                .run();
            })
            .map_err(|e| model_err(format!("cannot spawn model thread: {e}")))?;
        let info = match ready_rx.recv() {
            Ok(Ok(info)) => info,
            Ok(Err(message)) => {
                let _ = thread.join();
                return Err(model_err(message));
            }
            Err(_) => {
                let _ = thread.join();
                return Err(model_err("model thread exited during start-up".into()));
            }
        };
        Ok(Self {
            info,
            max_batch: batch.max_batch,
            reply_spin: batch.reply_spin,
            capacity,
            permits: Arc::new(Semaphore::new(capacity)),
            sender: Mutex::new(Some(tx)),
            thread: Mutex::new(Some(thread)),
            metrics,
        })
    }

    /// The loaded model's description.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// Largest batch this queue packs.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// Queue a validated request, or refuse it at once when `capacity` requests are already
    /// queued or running. The receiver yields the plan; dropping it withdraws the request.
    pub fn submit(
        &self,
        request: PlanRequest,
        deadline: Option<Instant>,
    ) -> Result<oneshot::Receiver<Reply>, PlanError> {
        self.submit_with(request, PlanOptions::default(), None, deadline)
    }

    /// [`ModelQueue::submit`] with sampler options and an optional warm start.
    pub fn submit_with(
        &self,
        request: PlanRequest,
        options: PlanOptions,
        warm: Option<WarmStart>,
        deadline: Option<Instant>,
    ) -> Result<oneshot::Receiver<Reply>, PlanError> {
        let permit = Arc::clone(&self.permits).try_acquire_owned().map_err(|_| {
            PlanError::Overloaded(format!(
                "model `{}` already has {} requests queued or running (the limit); retry later",
                self.info.name, self.capacity
            ))
        })?;
        let (reply, rx) = oneshot::channel();
        let entry = Entry {
            job: PlanJob {
                request,
                options,
                warm,
            },
            reply,
            enqueued: Instant::now(),
            deadline,
            _permit: permit,
        };
        let guard = self
            .sender
            .lock()
            .map_err(|_| PlanError::Unavailable("model queue lock poisoned".into()))?;
        let sender = guard.as_ref().ok_or_else(|| {
            PlanError::Unavailable(format!("model `{}` is shutting down", self.info.name))
        })?;
        sender.send(entry).map_err(|_| {
            PlanError::Unavailable(format!("model `{}` thread has stopped", self.info.name))
        })?;
        self.metrics
            .queue_depth
            .with_label_values(&[&self.info.name])
            .inc();
        Ok(rx)
    }

    /// Requests queued or running now.
    pub fn in_flight(&self) -> usize {
        self.capacity
            .saturating_sub(self.permits.available_permits())
    }

    /// Wait for the answer to a request [`ModelQueue::submit_with`] queued. While it is the
    /// model's only request in flight, for up to the batch config's `reply_spin`, the caller
    /// re-polls the answer and yields to the runtime in between instead of parking its thread:
    /// the answer is then sent on without waking a sleeping thread. With more requests in
    /// flight it parks as usual, leaving the cores to the model.
    pub async fn reply(&self, mut rx: oneshot::Receiver<Reply>) -> Reply {
        let stopped =
            || PlanError::Unavailable(format!("model `{}` thread stopped", self.info.name));
        if !self.reply_spin.is_zero() {
            let until = Instant::now() + self.reply_spin;
            while self.in_flight() <= 1 && Instant::now() < until {
                match rx.try_recv() {
                    Ok(reply) => return reply,
                    Err(oneshot::error::TryRecvError::Closed) => return Err(stopped()),
                    Err(oneshot::error::TryRecvError::Empty) => tokio::task::yield_now().await,
                }
            }
        }
        rx.await.unwrap_or_else(|_| Err(stopped()))
    }

    /// Stop taking requests, let the thread finish what is queued, and wait for it.
    pub fn close(&self) {
        if let Ok(mut s) = self.sender.lock() {
            s.take();
        }
        let handle = self.thread.lock().ok().and_then(|mut t| t.take());
        if let Some(handle) = handle
            && handle.join().is_err()
        {
            tracing::error!(model = %self.info.name, "model thread panicked outside a batch");
        }
    }
}

impl Drop for ModelQueue {
    fn drop(&mut self) {
        self.close();
    }
}

/// The servable model in `dir` (a diffusion bundle, a value-guided Diffuser or a policy).
fn load(dir: &Path, name: &str, backend: Backend) -> Result<Box<dyn Planner>, ModelError> {
    offdyn_planner::serve::load_servable(dir, name, backend)
}

/// One plan at the target context from the zero state, with a fixed seed.
fn warm_up(planner: &mut dyn Planner) -> Result<(), String> {
    let info = planner.info().clone();
    let request = PlanRequest {
        state: vec![0.0; info.obs_dim],
        context: TARGET_CONTEXT,
        guidance: None,
        steps: None,
        seed: Some(0),
        candidates: None,
    };
    let plans = catch_unwind(AssertUnwindSafe(|| planner.plan(&[PlanJob::new(request)])))
        .map_err(|p| format!("panicked: {}", panic_message(&p)))?
        .map_err(|e| e.to_string())?;
    let plan = plans.first().ok_or("returned no plan")?;
    check_shape(plan, &info)
}

/// A plan must have the shapes its model declares.
fn check_shape(plan: &Plan, info: &ModelInfo) -> Result<(), String> {
    let want = (
        info.act_dim,
        info.horizon * info.obs_dim,
        info.horizon * info.act_dim,
    );
    let got = (plan.action.len(), plan.states.len(), plan.actions.len());
    if want != got {
        return Err(format!(
            "plan has (action, states, actions) lengths {got:?}, manifest implies {want:?}"
        ));
    }
    // Never answer OK with a non-finite value: a controller would send it to its motors.
    for (field, values) in [
        ("action", &plan.action),
        ("planned_states", &plan.states),
        ("planned_actions", &plan.actions),
    ] {
        if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(format!(
                "the model produced a non-finite plan ({field}[{i}] is {v}); nothing was \
                 answered from it"
            ));
        }
    }
    Ok(())
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic payload".into())
}

/// Take what is queued, or block for one entry, then take more, up to `batch.max_batch`:
/// waiting up to `batch.max_wait` from the first entry for more, and, while the batch is
/// smaller than the callers expected back, up to `batch.fill_wait`. `None` once every sender
/// is gone and the queue is empty.
///
/// The callers expected back are those already queued when the batch began (they came while
/// the model was busy) plus the `previous` batch's (they were answered a moment ago, and a
/// closed-loop caller re-sends within a round trip). Counting the queued ones too lets a
/// split load merge again: with 32 callers in batches of 11 and 21, the 21-batch's callers are
/// waited for on top of the 11 that queued meanwhile, and the next batch takes all 32, where
/// waiting up to `previous` alone would keep them split for good.
fn collect_batch<T>(
    rx: &mpsc::Receiver<T>,
    batch: &BatchConfig,
    previous: usize,
) -> Option<Vec<T>> {
    let mut entries: Vec<T> = rx.try_iter().take(batch.max_batch).collect();
    let queued = entries.len();
    if entries.is_empty() {
        let first = match spin_recv(rx, batch.idle_spin) {
            Some(first) => first,
            None => rx.recv().ok()?,
        };
        entries.push(first);
    }
    let start = Instant::now();
    let wait_until = start + batch.max_wait;
    let fill_until = start + batch.fill_wait;
    let fill_to = (queued + previous).min(batch.max_batch);
    while entries.len() < batch.max_batch {
        match rx.try_recv() {
            Ok(e) => entries.push(e),
            Err(TryRecvError::Disconnected) => break,
            Err(TryRecvError::Empty) => {
                let now = Instant::now();
                let until = if entries.len() < fill_to {
                    wait_until.max(fill_until)
                } else {
                    wait_until
                };
                if now >= until {
                    break;
                }
                match rx.recv_timeout(until - now) {
                    Ok(e) => entries.push(e),
                    Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
                }
            }
        }
    }
    Some(entries)
}

/// Poll `rx` without sleeping for up to `spin`: the model thread stays on its core, so a
/// request that comes soon is taken without a thread wake-up. `None` if nothing came (or every
/// sender is gone); the caller then blocks.
fn spin_recv<T>(rx: &mpsc::Receiver<T>, spin: Duration) -> Option<T> {
    if spin.is_zero() {
        return None;
    }
    let until = Instant::now() + spin;
    loop {
        match rx.try_recv() {
            Ok(e) => return Some(e),
            Err(TryRecvError::Disconnected) => return None,
            Err(TryRecvError::Empty) if Instant::now() >= until => return None,
            Err(TryRecvError::Empty) => std::hint::spin_loop(),
        }
    }
}

/// The loop of the thread that owns one model.
struct ModelThread {
    planner: Box<dyn Planner>,
    rx: mpsc::Receiver<Entry>,
    batch: BatchConfig,
    metrics: Metrics,
    model: String,
}

impl ModelThread {
    fn run(mut self) {
        tracing::debug!(model = %self.model, "model thread serving");
        let mut previous = 1;
        while let Some(entries) = self.next_batch(previous) {
            previous = entries.len();
            let live = self.drop_gone(entries);
            if !live.is_empty() {
                self.run_batch(live);
            }
        }
        tracing::debug!(model = %self.model, "model thread stopped");
    }

    /// The next batch ([`collect_batch`]), taken off the queue-depth gauge.
    fn next_batch(&self, previous: usize) -> Option<Vec<Entry>> {
        let entries = collect_batch(&self.rx, &self.batch, previous)?;
        self.metrics
            .queue_depth
            .with_label_values(&[&self.model])
            .sub(entries.len() as i64);
        Some(entries)
    }

    /// Drop entries whose caller has gone or whose deadline passed, counting them.
    fn drop_gone(&self, entries: Vec<Entry>) -> Vec<Entry> {
        let now = Instant::now();
        let mut live = Vec::with_capacity(entries.len());
        for e in entries {
            if e.reply.is_closed() {
                self.metrics
                    .dropped
                    .with_label_values(&[&self.model, "caller_gone"])
                    .inc();
            } else if e.deadline.is_some_and(|d| d <= now) {
                self.metrics
                    .dropped
                    .with_label_values(&[&self.model, "deadline"])
                    .inc();
                e.answer(Err(PlanError::DeadlineExceeded(
                    "deadline passed while queued".into(),
                )));
            } else {
                live.push(e);
            }
        }
        live
    }

    fn run_batch(&mut self, entries: Vec<Entry>) {
        let started = Instant::now();
        let n = entries.len();
        let jobs: Vec<PlanJob> = entries.iter().map(|e| e.job.clone()).collect();
        let outcome = self.plan_guarded(&jobs);
        let inference_time = started.elapsed();
        let model = self.model.as_str();
        self.metrics
            .batch_size
            .with_label_values(&[model])
            .observe(n as f64);
        self.metrics
            .inference_time
            .with_label_values(&[model])
            .observe(inference_time.as_secs_f64());
        match outcome {
            Ok(plans) => {
                for (entry, plan) in entries.into_iter().zip(plans) {
                    let queue_time = started.saturating_duration_since(entry.enqueued);
                    entry.answer(Ok(Planned {
                        plan,
                        batch_size: n,
                        queue_time,
                        inference_time,
                    }));
                }
            }
            Err(e) if n == 1 => {
                if let Some(entry) = entries.into_iter().next() {
                    entry.answer(Err(e));
                }
            }
            Err(e) => {
                tracing::warn!(model, batch = n, error = %e, "batch failed; retrying one by one");
                for entry in entries {
                    let one_started = Instant::now();
                    let result = self.plan_guarded(std::slice::from_ref(&entry.job));
                    let queue_time = started.saturating_duration_since(entry.enqueued);
                    let reply = result.map(|mut plans| Planned {
                        plan: plans.remove(0),
                        batch_size: 1,
                        queue_time,
                        inference_time: one_started.elapsed(),
                    });
                    entry.answer(reply);
                }
            }
        }
    }

    /// [`Planner::plan`] with panics caught and the result count and shapes checked.
    fn plan_guarded(&mut self, jobs: &[PlanJob]) -> Result<Vec<Plan>, PlanError> {
        let model = self.model.clone();
        let planner = &mut self.planner;
        let result = catch_unwind(AssertUnwindSafe(|| planner.plan(jobs)));
        let fail = |cause: &str| {
            self.metrics
                .batch_failures
                .with_label_values(&[&model, cause])
                .inc()
        };
        match result {
            Err(panic) => {
                fail("panic");
                let msg = panic_message(&panic);
                tracing::error!(model, panic = %msg, "model panicked; batch failed, still serving");
                Err(PlanError::Internal(format!(
                    "model `{model}` failed: {msg}"
                )))
            }
            Ok(Err(ModelError::Request(msg))) => {
                fail("error");
                Err(PlanError::Invalid(msg))
            }
            Ok(Err(e)) => {
                fail("error");
                Err(PlanError::Internal(format!("model `{model}` failed: {e}")))
            }
            Ok(Ok(plans)) if plans.len() != jobs.len() => {
                fail("error");
                Err(PlanError::Internal(format!(
                    "model `{model}` returned {} plans for {} requests",
                    plans.len(),
                    jobs.len()
                )))
            }
            Ok(Ok(plans)) => {
                let info = self.planner.info();
                if let Some(msg) = plans.iter().find_map(|p| check_shape(p, info).err()) {
                    fail("error");
                    return Err(PlanError::Internal(format!("model `{model}`: {msg}")));
                }
                Ok(plans)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(max_wait_ms: u64, fill_wait_ms: u64) -> BatchConfig {
        BatchConfig {
            max_batch: 8,
            max_wait: Duration::from_millis(max_wait_ms),
            fill_wait: Duration::from_millis(fill_wait_ms),
            idle_spin: Duration::ZERO,
            reply_spin: Duration::ZERO,
        }
    }

    #[test]
    fn the_idle_spin_takes_what_comes_and_gives_up_after_its_time() {
        let (tx, rx) = mpsc::channel();
        let spin = Duration::from_secs(10);
        // An entry that arrives during the spin is taken by it.
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            tx.send(7).unwrap();
            tx
        });
        assert_eq!(spin_recv(&rx, spin), Some(7));
        let tx = sender.join().unwrap();
        // Nothing comes: the spin ends after its time, and a zero spin does not poll at all.
        let t = Instant::now();
        assert_eq!(spin_recv(&rx, Duration::from_millis(30)), None);
        assert!(
            t.elapsed() >= Duration::from_millis(30),
            "{:?}",
            t.elapsed()
        );
        tx.send(8).unwrap();
        assert_eq!(spin_recv(&rx, Duration::ZERO), None);
        // With the spin on, a batch still collects as before.
        let mut with_spin = config(0, 0);
        with_spin.idle_spin = Duration::from_millis(5);
        assert_eq!(collect_batch(&rx, &with_spin, 1), Some(vec![8]));
        // Every sender gone: the spin stops at once instead of running out its time.
        drop(tx);
        let t = Instant::now();
        assert_eq!(spin_recv(&rx, spin), None);
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    }

    /// Sends `items` from another thread, each `gap` after the one before.
    fn send_later(
        tx: &mpsc::Sender<i32>,
        items: std::ops::Range<i32>,
        gap: Duration,
    ) -> JoinHandle<()> {
        let tx = tx.clone();
        std::thread::spawn(move || {
            for i in items {
                std::thread::sleep(gap);
                tx.send(i).unwrap();
            }
        })
    }

    #[test]
    fn a_lone_caller_never_waits_to_fill() {
        let (tx, rx) = mpsc::channel();
        // The caller answered last sends again after the batch began: previous batch 1 and
        // nothing queued, so the 10 s fill wait does not apply.
        let sender = send_later(&tx, 1..2, Duration::from_millis(20));
        let t = Instant::now();
        assert_eq!(collect_batch(&rx, &config(0, 10_000), 1), Some(vec![1]));
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
        sender.join().unwrap();
        // What is queued is taken whole, with no wait, up to max_batch.
        for i in 0..10 {
            tx.send(i).unwrap();
        }
        assert_eq!(
            collect_batch(&rx, &config(0, 0), 8).map(|v| v.len()),
            Some(8)
        );
        assert_eq!(
            collect_batch(&rx, &config(0, 0), 8).map(|v| v.len()),
            Some(2)
        );
    }

    #[test]
    fn a_smaller_batch_waits_for_the_previous_size_then_stops_waiting() {
        let (tx, rx) = mpsc::channel();
        // Previous batch 3, nothing queued: the first entry is waited for as always, then the
        // batch waits (up to 10 s) until the other two arrived, no longer.
        let sender = send_later(&tx, 0..3, Duration::from_millis(50));
        let t = Instant::now();
        assert_eq!(
            collect_batch(&rx, &config(0, 10_000), 3),
            Some(vec![0, 1, 2])
        );
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
        sender.join().unwrap();
        // Nobody else comes: the wait ends after fill_wait with what there is.
        tx.send(3).unwrap();
        let t = Instant::now();
        assert_eq!(collect_batch(&rx, &config(0, 100), 3), Some(vec![3]));
        assert!(t.elapsed() >= Duration::from_millis(100));
        drop(tx);
        assert_eq!(collect_batch(&rx, &config(0, 100), 3), None);
    }

    #[test]
    fn a_split_load_merges_into_one_batch() {
        let (tx, rx) = mpsc::channel();
        // Two callers queued while the model ran a batch of two others: all four are expected
        // back, and the batch waits (up to 10 s) for the two just answered.
        tx.send(0).unwrap();
        tx.send(1).unwrap();
        let sender = send_later(&tx, 2..4, Duration::from_millis(30));
        let t = Instant::now();
        assert_eq!(
            collect_batch(&rx, &config(0, 10_000), 2),
            Some(vec![0, 1, 2, 3])
        );
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
        sender.join().unwrap();
        // The wait never reaches past max_batch (8): eight queued after a batch of eight are
        // taken at once.
        for i in 0..8 {
            tx.send(i).unwrap();
        }
        let t = Instant::now();
        assert_eq!(
            collect_batch(&rx, &config(0, 10_000), 8).map(|v| v.len()),
            Some(8)
        );
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    }

    /// A real planner (the committed default bundle) that panics on a request whose first
    /// state value is [`POISON`] and fails with an error on [`FAIL`]: a fault injected into
    /// one request of a batch.
    struct Faulty(Box<dyn Planner>);

    const POISON: f32 = 12_345.0;
    const FAIL: f32 = -12_345.0;

    impl Planner for Faulty {
        fn info(&self) -> &ModelInfo {
            self.0.info()
        }
        fn plan(&mut self, jobs: &[PlanJob]) -> Result<Vec<Plan>, ModelError> {
            if jobs.iter().any(|j| j.request.state[0] == POISON) {
                panic!("injected panic");
            }
            if jobs.iter().any(|j| j.request.state[0] == FAIL) {
                return Err(ModelError::Request("injected failure".into()));
            }
            self.0.plan(jobs)
        }
    }

    fn default_bundle() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/bundles/default")
    }

    fn request(first: f32, obs_dim: usize, seed: u64) -> PlanRequest {
        let mut state = vec![0.1; obs_dim];
        state[0] = first;
        PlanRequest {
            state,
            context: TARGET_CONTEXT,
            guidance: None,
            steps: None,
            seed: Some(seed),
            candidates: None,
        }
    }

    #[test]
    fn a_panicking_or_failing_request_fails_alone_and_the_thread_keeps_serving() {
        let metrics = Metrics::new().unwrap();
        let planner = load(&default_bundle(), "m", Backend::default()).unwrap();
        let obs_dim = planner.info().obs_dim;
        // The reference: each good request planned alone by the real planner.
        let mut reference = load(&default_bundle(), "m", Backend::default()).unwrap();
        let (_tx, rx) = mpsc::channel::<Entry>();
        let mut thread = ModelThread {
            planner: Box::new(Faulty(planner)),
            rx,
            batch: config(0, 0),
            metrics: metrics.clone(),
            model: "m".into(),
        };
        let permits = Arc::new(Semaphore::new(16));
        let firsts = [0.2, POISON, 0.3, FAIL, 0.4];
        let mut replies = Vec::new();
        let entries: Vec<Entry> = firsts
            .iter()
            .enumerate()
            .map(|(i, &first)| {
                let (reply, rx) = oneshot::channel();
                replies.push(rx);
                Entry {
                    job: PlanJob::new(request(first, obs_dim, i as u64)),
                    reply,
                    enqueued: Instant::now(),
                    deadline: None,
                    _permit: permits.clone().try_acquire_owned().unwrap(),
                }
            })
            .collect();
        thread.run_batch(entries);
        for (i, (mut rx, &first)) in replies.into_iter().zip(&firsts).enumerate() {
            let reply = rx.try_recv().expect("every request is answered");
            match first {
                POISON => match reply {
                    Err(PlanError::Internal(m)) => assert!(m.contains("injected panic"), "{m}"),
                    other => panic!("request {i}: expected an internal error, got {other:?}"),
                },
                FAIL => match reply {
                    Err(PlanError::Invalid(m)) => assert!(m.contains("injected failure"), "{m}"),
                    other => {
                        panic!("request {i}: expected an invalid-argument error, got {other:?}")
                    }
                },
                _ => {
                    let planned = reply.unwrap_or_else(|e| panic!("request {i}: {e:?}"));
                    assert_eq!(planned.batch_size, 1, "retried one by one");
                    let alone = reference
                        .plan(&[PlanJob::new(request(first, obs_dim, i as u64))])
                        .unwrap();
                    assert_eq!(
                        planned.plan, alone[0],
                        "request {i}: the plan it gets alone"
                    );
                }
            }
        }
        // Every permit came back, the failures are counted by cause, and the thread serves on.
        assert_eq!(permits.available_permits(), 16);
        let failures = |cause: &str| {
            metrics
                .batch_failures
                .with_label_values(&["m", cause])
                .get()
        };
        // The batch panicked once, then the poisoned request alone panicked again.
        assert_eq!(failures("panic"), 2);
        assert_eq!(failures("error"), 1);
        let (reply, mut rx) = oneshot::channel();
        thread.run_batch(vec![Entry {
            job: PlanJob::new(request(0.5, obs_dim, 9)),
            reply,
            enqueued: Instant::now(),
            deadline: None,
            _permit: permits.clone().try_acquire_owned().unwrap(),
        }]);
        let after = rx.try_recv().unwrap().expect("serves after a panic");
        assert_eq!(after.batch_size, 1);
        assert!(after.plan.action.iter().all(|v| v.is_finite()));
    }
}
