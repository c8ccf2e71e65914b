//! The agent's side of the conversation, on tokio: sends, waits, rejoins a restarted server and
//! moves the job to another server when its own is gone. Every wait `select!`s over the
//! downlink, the servers' liveliness, the agent's stop and the next timer (reply deadline,
//! resync, failover, a busy server's retry), so nothing is polled.

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::Point3;
use protocol::keys;
use protocol::messages::{
    self, HandedPlan, HandedReachability, Message, RobotDescription, WirePose,
};
use protocol::placement;
use tokio::time::Instant as TokioInstant;

use super::{zerr, AgentError, AgentStatus, ProgressHook};
use crate::robot::StopSignal;

type SampleSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// How often the live servers are asked for while the agent's server is gone: after this
/// session moves to another router, tokens already there may not be announced again.
const PROBE_INTERVAL: Duration = Duration::from_millis(500);

/// A view space as a server sent it.
#[derive(Clone, Debug)]
pub(super) struct ViewSpace {
    pub center: Point3<f64>,
    pub size: f64,
    pub candidates: Vec<WirePose>,
    pub reference_count: u32,
}

impl ViewSpace {
    /// Whether `other` is the same view space (a server re-sending it), up to rounding.
    fn same_as(&self, other: &ViewSpace) -> bool {
        let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-6);
        self.candidates.len() == other.candidates.len()
            && close(
                self.center.coords.as_slice(),
                other.center.coords.as_slice(),
            )
            && (self.size - other.size).abs() <= 1e-6
            && self.candidates.iter().zip(&other.candidates).all(|(a, b)| {
                close(&a.translation, &b.translation) && close(&a.rotation, &b.rotation)
            })
    }
}

/// What a wait ended with.
pub(super) enum Waited<T> {
    /// What it waited for.
    Got(T),
    /// The server sent another view space (the job moved to a server whose planning settings
    /// differ): the job starts over from it.
    NewViewSpace(ViewSpace),
}

/// What a message from the server amounts to, past what every wait handles.
enum Handled {
    Nothing,
    Message(Box<Message>),
    NewViewSpace(ViewSpace),
}

pub(super) struct Link<'a> {
    pub session: &'a zenoh::Session,
    pub robot: String,
    pub description: RobotDescription,
    pub downlink: SampleSubscriber,
    pub servers_alive: SampleSubscriber,
    /// Servers whose liveliness token is present.
    pub live: BTreeSet<String>,
    /// The server the agent talks to.
    pub server: Option<String>,
    /// When the current server's token disappeared (it is gone while this is set).
    pub lost_at: Option<Instant>,
    pub failover: Duration,
    pub timeout: Duration,
    pub resync: Duration,
    pub hello: Message,
    pub job: Option<String>,
    /// What the agent sent for the job that a restarted server may lack (replayed on resume).
    pub journal: Vec<Message>,
    /// The plan received (handed over with the journal when the job moves).
    pub plan: Option<HandedPlan>,
    /// The view space the job works in (a different one starts the job over).
    pub view_space: Option<ViewSpace>,
    /// Times the agent (re)joined a server for the job: resumes and handovers.
    pub joins: u32,
    /// When the live servers were last asked for.
    pub last_probe: Instant,
    pub last_heard: Instant,
    /// A busy server's answer: the hello goes again then.
    pub retry_at: Option<Instant>,
    pub status: Arc<Mutex<AgentStatus>>,
    pub hook: Option<ProgressHook>,
    pub stop: StopSignal,
    /// Every view is captured: a stop waits for the server's acknowledgement.
    pub finishing: bool,
}

impl Link<'_> {
    fn check_stop(&self) -> Result<(), AgentError> {
        if self.stop.stop_requested() && !self.finishing {
            return Err(AgentError::Cancelled("the agent is stopping".into()));
        }
        Ok(())
    }

    pub async fn send(&self, message: &Message) -> Result<(), AgentError> {
        let server = self
            .server
            .as_deref()
            .ok_or(AgentError::Timeout(self.timeout, "a planning server"))?;
        let key = keys::robot_uplink(&self.robot, server)
            .map_err(|e| AgentError::Config(e.to_string()))?;
        let bytes = messages::encode(message).map_err(|e| AgentError::Config(e.to_string()))?;
        self.session
            .put(key, bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .map_err(zerr)
    }

    /// Sends and remembers for replay.
    pub async fn send_journaled(&mut self, message: Message) -> Result<(), AgentError> {
        self.send(&message).await?;
        self.journal.push(message);
        Ok(())
    }

    /// Sends a re-plan request, journaled in place of any earlier one: a server that missed it
    /// (restarted, or taking the job over) gets the latest again on resume, and answers an
    /// earlier one with the revision it holds.
    pub async fn send_replan_request(&mut self, request: Message) -> Result<(), AgentError> {
        self.journal
            .retain(|m| !matches!(m, Message::ReplanRequest { .. }));
        self.send_journaled(request).await
    }

    pub fn update(&self, f: impl FnOnce(&mut AgentStatus)) {
        if let Ok(mut s) = self.status.lock() {
            f(&mut s);
            if let Some(hook) = &self.hook {
                (hook.0)(&s);
            }
        }
    }

    /// The job starts over from `view_space`: what was measured over the old one (reachability,
    /// references, plan, captures) is dropped from what a server gets again.
    pub fn start_over(&mut self, view_space: ViewSpace) {
        self.journal
            .retain(|m| matches!(m, Message::CarvingCapture { .. }));
        self.plan = None;
        self.finishing = false;
        self.view_space = Some(view_space);
        self.update(|s| {
            s.replans += 1;
            s.captured = 0;
            s.unreachable = 0;
        });
    }

    /// Re-announces the job (the server answers with its stage and what the agent waits for).
    async fn resume(&mut self) -> Result<(), AgentError> {
        let Some(job) = self.job.clone() else {
            return self.send(&self.hello).await;
        };
        let mut hello = self.hello.clone();
        if let Message::Hello { resume_job, .. } = &mut hello {
            *resume_job = Some(job);
        }
        self.last_heard = Instant::now();
        self.joins += 1;
        self.update(|s| s.resumes += 1);
        self.send(&hello).await
    }

    /// The job with everything the agent sent and received for it, for a new server.
    fn handover(&self, job: &str) -> Message {
        let mut carving = Vec::new();
        let mut reachability = None;
        for m in &self.journal {
            match m {
                Message::CarvingCapture { captures, .. } => carving = captures.clone(),
                Message::Reachability {
                    reachable,
                    reference_views,
                    captures,
                    ..
                } => {
                    reachability = Some(HandedReachability {
                        reachable: reachable.clone(),
                        reference_views: reference_views.clone(),
                        captures: captures.clone(),
                    })
                }
                _ => {}
            }
        }
        Message::Handover {
            robot: self.robot.clone(),
            description: self.description.clone(),
            job: job.to_string(),
            carving,
            reachability,
            plan: self.plan.clone(),
        }
    }

    /// Talks to `server` from now on: a job in progress is handed over, else the hello goes
    /// there.
    async fn move_to(&mut self, server: String) -> Result<(), AgentError> {
        tracing::info!(
            "{}: server {} gone; moving to {server}",
            self.robot,
            self.server.as_deref().unwrap_or("-")
        );
        self.server = Some(server.clone());
        self.lost_at = None;
        self.last_heard = Instant::now();
        self.joins += 1;
        self.update(|s| {
            s.server = Some(server);
            s.server_present = true;
            s.handovers += 1;
        });
        match self.job.clone() {
            Some(job) => self.send(&self.handover(&job)).await,
            None => self.send(&self.hello).await,
        }
    }

    /// One change of a server's liveliness: the agent's server coming back gets a resume.
    async fn on_server_token(&mut self, sample: &zenoh::sample::Sample) -> Result<(), AgentError> {
        let Some(id) = keys::id_after(sample.key_expr().as_str(), "server") else {
            return Ok(());
        };
        let ours = self.server.as_deref() == Some(id);
        if sample.kind() == zenoh::sample::SampleKind::Delete {
            self.live.remove(id);
            if ours && self.lost_at.is_none() {
                self.lost_at = Some(Instant::now());
                self.update(|s| s.server_present = false);
                tracing::warn!("server {id} gone; waiting for it or another");
            }
        } else {
            self.live.insert(id.to_string());
            if ours && self.lost_at.is_some() {
                self.lost_at = None;
                self.update(|s| s.server_present = true);
                tracing::info!("server {id} present again; re-announcing");
                self.resume().await?;
            }
        }
        Ok(())
    }

    /// When the agent's server has been gone for `failover`: it answers again (resume), or the
    /// job moves to the live server of the robot's choice.
    async fn check_failover(&mut self) -> Result<(), AgentError> {
        if self.lost_at.is_none_or(|at| at.elapsed() < self.failover) {
            return Ok(());
        }
        if self.last_probe.elapsed() >= PROBE_INTERVAL {
            self.last_probe = Instant::now();
            self.probe_servers().await;
        }
        if let Some(current) = self.server.clone().filter(|s| self.live.contains(s)) {
            self.lost_at = None;
            self.update(|s| s.server_present = true);
            tracing::info!("server {current} answers again; re-announcing");
            return self.resume().await;
        }
        let next = placement::server_for(&self.robot, self.live.iter().map(String::as_str))
            .map(str::to_string);
        if let Some(next) = next {
            self.move_to(next).await?;
        }
        Ok(())
    }

    /// The servers' liveliness changes that arrived meanwhile, then the failover check.
    pub async fn poll_server(&mut self) -> Result<(), AgentError> {
        while let Ok(Some(sample)) = self.servers_alive.try_recv() {
            self.on_server_token(&sample).await?;
        }
        self.check_failover().await
    }

    /// The live servers now (a liveliness query answers every present token at once).
    async fn live_servers(&self) -> BTreeSet<String> {
        let Ok(replies) = self
            .session
            .liveliness()
            .get(keys::all_servers_liveliness())
            .timeout(PROBE_INTERVAL)
            .await
        else {
            return BTreeSet::new();
        };
        let mut live = BTreeSet::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                if let Some(id) = keys::id_after(sample.key_expr().as_str(), "server") {
                    live.insert(id.to_string());
                }
            }
        }
        live
    }

    /// Replaces the set of live servers by a liveliness query's answer (when one comes).
    async fn probe_servers(&mut self) {
        let live = self.live_servers().await;
        if !live.is_empty() {
            self.live = live;
        }
    }

    /// Waits until a server's liveliness token is present and picks the server for this job.
    pub async fn wait_for_server(&mut self) -> Result<(), AgentError> {
        let deadline = TokioInstant::now() + self.timeout;
        self.live.extend(self.live_servers().await);
        while self.live.is_empty() {
            self.check_stop()?;
            tokio::select! {
                sample = self.servers_alive.recv_async() => {
                    let sample = sample.map_err(zerr)?;
                    self.on_server_token(&sample).await?;
                    if !self.live.is_empty() {
                        // Others that started with it answer the query together.
                        self.live.extend(self.live_servers().await);
                    }
                }
                _ = tokio::time::sleep_until(deadline) => break,
                _ = self.stop.stopped() => {}
            }
        }
        let Some(server) = placement::server_for(&self.robot, self.live.iter().map(String::as_str))
            .map(str::to_string)
        else {
            return Err(AgentError::Timeout(
                self.timeout,
                "a planning server's liveliness token",
            ));
        };
        self.server = Some(server.clone());
        self.lost_at = None;
        self.update(|s| {
            s.server = Some(server);
            s.server_present = true;
        });
        Ok(())
    }

    /// Another live server after the current one in this robot's preference order.
    fn next_server(&self) -> Option<String> {
        let ranked = placement::ranked(&self.robot, self.live.iter().map(String::as_str));
        let at = ranked
            .iter()
            .position(|s| Some(*s) == self.server.as_deref())?;
        let next = ranked[(at + 1) % ranked.len()];
        (Some(next) != self.server.as_deref()).then(|| next.to_string())
    }

    /// The earliest instant something is due: the deadline, a resync, a failover check or
    /// probe, a busy server's retry.
    fn next_due(&self, deadline: Instant) -> Instant {
        let mut due = deadline;
        if self.job.is_some() {
            due = due.min(self.last_heard + self.resync);
        }
        if let Some(at) = self.lost_at {
            due = due.min((at + self.failover).max(self.last_probe + PROBE_INTERVAL));
        }
        if let Some(at) = self.retry_at {
            due = due.min(at);
        }
        due
    }

    /// Does what is due now (see [`Link::next_due`]).
    async fn on_due(&mut self) -> Result<(), AgentError> {
        self.check_failover().await?;
        if self.job.is_some() && self.last_heard.elapsed() >= self.resync {
            self.resume().await?;
        }
        if self.retry_at.is_some_and(|at| Instant::now() >= at) {
            self.retry_at = None;
            if self.job.is_none() {
                // Another live server may have room: try the next one.
                if let Some(next) = self.next_server() {
                    self.server = Some(next.clone());
                    self.update(|s| s.server = Some(next));
                }
                self.send(&self.hello).await?;
            }
        }
        Ok(())
    }

    /// Waits for the next message accepted by `want`; server errors and cancels end the wait,
    /// and so does another view space than the job's. A restarted server is rejoined on the way
    /// (the wait starts over).
    pub async fn wait_for<T>(
        &mut self,
        what: &'static str,
        mut want: impl FnMut(Message) -> Option<T>,
    ) -> Result<Waited<T>, AgentError> {
        let mut deadline = Instant::now() + self.timeout;
        // A server that keeps answering resumes but never sends what is awaited is a fault too.
        let hard_deadline = Instant::now() + 4 * self.timeout;
        loop {
            self.check_stop()?;
            self.on_due().await?;
            if Instant::now() >= deadline.min(hard_deadline) {
                return Err(AgentError::Timeout(self.timeout, what));
            }
            let due = TokioInstant::from_std(self.next_due(deadline.min(hard_deadline)));
            tokio::select! {
                sample = self.downlink.recv_async() => {
                    let sample = sample.map_err(zerr)?;
                    match self.handle(&sample, &mut deadline).await? {
                        Handled::Message(m) => {
                            if let Some(t) = want(*m) {
                                return Ok(Waited::Got(t));
                            }
                        }
                        Handled::NewViewSpace(v) => return Ok(Waited::NewViewSpace(v)),
                        Handled::Nothing => {}
                    }
                }
                sample = self.servers_alive.recv_async() => {
                    let sample = sample.map_err(zerr)?;
                    self.on_server_token(&sample).await?;
                }
                _ = tokio::time::sleep_until(due) => {}
                _ = self.stop.stopped(), if !self.finishing => {}
            }
        }
    }

    /// Handles what every wait handles (errors and cancels end it, busy replies, a resuming
    /// server's ack, the view space again); returns any other message of the agent's server.
    async fn handle(
        &mut self,
        sample: &zenoh::sample::Sample,
        deadline: &mut Instant,
    ) -> Result<Handled, AgentError> {
        // Only the server that holds the job speaks for it (one that lost it after a handover
        // may still answer late).
        if keys::id_after(sample.key_expr().as_str(), "down") != self.server.as_deref() {
            return Ok(Handled::Nothing);
        }
        self.last_heard = Instant::now();
        let message = match messages::decode(&sample.payload().to_bytes()) {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!("undecodable message from the server: {e}");
                return Ok(Handled::Nothing);
            }
        };
        let ours = |j: &str| self.job.as_deref() == Some(j);
        match message {
            Message::Error { kind, message, job } if job.as_deref().is_none_or(&ours) => {
                Err(AgentError::Server { kind, message })
            }
            Message::Cancel { reason, job } if ours(&job) => Err(AgentError::Cancelled(reason)),
            Message::Busy { retry_after_ms } => {
                let pause = Duration::from_millis(retry_after_ms.clamp(100, 10_000));
                tracing::info!("server busy; retrying in {pause:?}");
                self.retry_at = Some(Instant::now() + pause);
                *deadline += pause;
                Ok(Handled::Nothing)
            }
            Message::HelloAck { job, .. } if ours(&job) => {
                // The (restarted) server knows the job: replay what it may lack.
                *deadline = Instant::now() + self.timeout;
                for m in &self.journal {
                    self.send(m).await?;
                }
                Ok(Handled::Nothing)
            }
            Message::ViewSpace {
                job,
                center,
                size,
                candidates,
                reference_count,
            } if ours(&job) => {
                let view_space = ViewSpace {
                    center: Point3::from(center),
                    size,
                    candidates,
                    reference_count,
                };
                match &self.view_space {
                    None => Ok(Handled::Message(Box::new(Message::ViewSpace {
                        job,
                        center,
                        size,
                        candidates: view_space.candidates,
                        reference_count,
                    }))),
                    Some(current) if current.same_as(&view_space) => Ok(Handled::Nothing),
                    Some(_) => {
                        tracing::warn!(
                            "{}: the server sent another view space for {job}; starting over \
                             from it",
                            self.robot
                        );
                        Ok(Handled::NewViewSpace(view_space))
                    }
                }
            }
            other => Ok(Handled::Message(Box::new(other))),
        }
    }

    /// Between two steps of execution: the servers' liveliness, then what arrived on the
    /// downlink meanwhile (errors and cancels end the job, another view space starts it over,
    /// the rest is dropped: a capture status sent then is older than the uploads that
    /// followed it).
    pub async fn between_steps(&mut self) -> Result<Option<ViewSpace>, AgentError> {
        self.poll_server().await?;
        let mut deadline = Instant::now() + self.timeout;
        while let Some(sample) = self.downlink.try_recv().map_err(zerr)? {
            if let Handled::NewViewSpace(v) = self.handle(&sample, &mut deadline).await? {
                return Ok(Some(v));
            }
        }
        Ok(None)
    }
}
