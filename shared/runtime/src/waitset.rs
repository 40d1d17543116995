//! The run loop every event-driven stage shares: one iceoryx2 WaitSet over the
//! stage's listeners and intervals, dispatching to the stage's handlers.
//!
//! A stage keeps its ports and state in one struct that implements [`Handlers`];
//! its listeners stay outside that struct (the WaitSet borrows them), so the
//! handlers take the state by `&mut self` without a second borrow:
//!
//! ```ignore
//! let mut stage = Tracker { /* ports, state */ };
//! run_waitset("tracker-0", &[&frame_listener], &[STATS_EVERY], &mut stage)?;
//! stage.finish()
//! ```

use std::time::Duration;

use iceoryx2::prelude::*;
use skywatch_contract::Ipc;
use tracing::warn;

use crate::{EventListener, IpcContext};

/// What a handler asks of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Wait for the next event.
    Continue,
    /// Leave the loop (the stage was asked to stop, or its work is done).
    Stop,
}

/// What a stage does when its WaitSet wakes it.
pub trait Handlers {
    /// Listener `source` (its index in [`run_waitset`]'s `listeners`) fired. Its
    /// pending notifications are already consumed; the handler drains the
    /// samples behind them.
    fn on_event(&mut self, source: usize) -> anyhow::Result<Flow>;

    /// Interval `tick` (its index in [`run_waitset`]'s `ticks`) elapsed.
    fn on_tick(&mut self, tick: usize) -> anyhow::Result<Flow>;
}

/// Waits in one WaitSet on `listeners` and on the intervals `ticks`, calling
/// `handlers` for each attachment that woke it, until a handler returns
/// [`Flow::Stop`] or an error, or the process is asked to terminate
/// (SIGINT/SIGTERM, seen by the node's signal handling).
///
/// A handler's error ends the loop and is returned. The WaitSet ending on its
/// own error is logged with `stage` and is not an error of the stage: what the
/// stage holds is still saved by its caller.
pub fn run_waitset(
    stage: &str,
    listeners: &[&EventListener],
    ticks: &[Duration],
    handlers: &mut impl Handlers,
) -> anyhow::Result<()> {
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .ipc(format_args!("{stage}: waitset"))?;
    let events = listeners
        .iter()
        .map(|l| waitset.attach_notification(*l))
        .collect::<Result<Vec<_>, _>>()
        .ipc(format_args!("{stage}: attaching a listener"))?;
    let intervals = ticks
        .iter()
        .map(|t| waitset.attach_interval(*t))
        .collect::<Result<Vec<_>, _>>()
        .ipc(format_args!("{stage}: attaching an interval"))?;
    let mut failure = None;
    let result = waitset.wait_and_process(|id| {
        let outcome = if let Some(k) = events.iter().position(|g| id.has_event_from(g)) {
            let _ = listeners[k].try_wait(|_| {});
            handlers.on_event(k)
        } else if let Some(k) = intervals.iter().position(|g| id.has_event_from(g)) {
            handlers.on_tick(k)
        } else {
            Ok(Flow::Continue)
        };
        match outcome {
            Ok(Flow::Continue) => CallbackProgression::Continue,
            Ok(Flow::Stop) => CallbackProgression::Stop,
            Err(e) => {
                failure = Some(e);
                CallbackProgression::Stop
            }
        }
    });
    if let Some(e) = failure {
        return Err(e);
    }
    if let Err(e) = result {
        warn!("{stage}: waitset ended: {e:?}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    type Notifier = iceoryx2::port::notifier::Notifier<Ipc>;

    /// An event service of its own and its two ends.
    fn event_pair(tag: &str) -> (Node<Ipc>, Notifier, EventListener) {
        let node = crate::create_node(&format!("waitset-test-{tag}-{}", std::process::id()))
            .expect("node");
        let name = ServiceName::new(&format!(
            "skywatch/test/waitset/{tag}/{}",
            std::process::id()
        ))
        .expect("service name");
        let svc = node
            .service_builder(&name)
            .event()
            .open_or_create()
            .expect("event service");
        let notifier = svc.notifier_builder().create().expect("notifier");
        let listener = svc.listener_builder().create().expect("listener");
        (node, notifier, listener)
    }

    /// Notifies on the first tick, stops on the event (or errs, when asked).
    struct Probe {
        notifier: Notifier,
        ticks: Vec<usize>,
        events: Vec<usize>,
        fail_on_event: bool,
    }

    impl Handlers for Probe {
        fn on_event(&mut self, source: usize) -> anyhow::Result<Flow> {
            self.events.push(source);
            if self.fail_on_event {
                anyhow::bail!("the handler failed");
            }
            Ok(Flow::Stop)
        }

        fn on_tick(&mut self, tick: usize) -> anyhow::Result<Flow> {
            self.ticks.push(tick);
            if self.ticks.len() == 1 {
                self.notifier.notify().expect("notify");
            }
            // A stuck loop ends the test instead of hanging it.
            Ok(if self.ticks.len() > 200 {
                Flow::Stop
            } else {
                Flow::Continue
            })
        }
    }

    #[test]
    fn a_notification_reaches_the_handler_of_its_listener_and_stop_ends_the_loop() {
        let (_node, notifier, listener) = event_pair("stop");
        let mut probe = Probe {
            notifier,
            ticks: Vec::new(),
            events: Vec::new(),
            fail_on_event: false,
        };
        run_waitset(
            "test",
            &[&listener],
            &[Duration::from_millis(5)],
            &mut probe,
        )
        .expect("the loop ends without error");
        assert_eq!(probe.events, vec![0], "one event, from listener 0");
        assert!(!probe.ticks.is_empty() && probe.ticks.iter().all(|&t| t == 0));
        assert!(probe.ticks.len() <= 200, "the loop stopped on the event");
        // The handler saw the notification consumed: nothing is left pending.
        assert_eq!(listener.try_wait(|_| {}).expect("listener"), 0);
    }

    #[test]
    fn a_handler_error_ends_the_loop_and_is_returned() {
        let (_node, notifier, listener) = event_pair("error");
        let mut probe = Probe {
            notifier,
            ticks: Vec::new(),
            events: Vec::new(),
            fail_on_event: true,
        };
        let err = run_waitset(
            "test",
            &[&listener],
            &[Duration::from_millis(5)],
            &mut probe,
        )
        .expect_err("the handler's error is the loop's");
        assert!(err.to_string().contains("the handler failed"), "{err}");
        assert_eq!(probe.events, vec![0]);
    }
}
