//! The janitor: removes the resources of dead nodes on a thread of its own, so the supervisor's
//! event loop never blocks in iceoryx2's clean-up (which may wait on a dead process's locks).
//!
//! The supervisor asks for a clean-up when a stage died and nothing needs its queues any more:
//! when its successor is ready (until then a lossless producer upstream stays blocked on the
//! dead consumer's full queue, which is what keeps the resend history sufficient), or when it
//! is not restarted.

use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use ins_runtime::Domain;
use ins_runtime::cleanup::cleanup_dead_nodes;

/// The clean-up thread.
pub struct Janitor {
    requests: Option<Sender<()>>,
    done: Receiver<Result<usize, String>>,
    handle: Option<JoinHandle<()>>,
}

impl Janitor {
    /// Starts the thread for `domain`.
    pub fn start(domain: &Domain) -> Janitor {
        let (req_tx, req_rx) = channel::<()>();
        let (done_tx, done_rx) = channel();
        let domain = domain.clone();
        let handle = std::thread::Builder::new()
            .name("janitor".into())
            .spawn(move || {
                while req_rx.recv().is_ok() {
                    // Requests that piled up meanwhile are served by this one pass.
                    while req_rx.try_recv().is_ok() {}
                    let r = cleanup_dead_nodes(&domain).map(|r| r.removed);
                    if done_tx.send(r).is_err() {
                        break;
                    }
                }
            })
            .ok();
        Janitor {
            requests: Some(req_tx),
            done: done_rx,
            handle,
        }
    }

    /// Asks for a clean-up pass.
    pub fn request(&mut self) {
        if let Some(tx) = &self.requests {
            let _ = tx.send(());
        }
    }

    /// Dead nodes removed by passes that finished since the last call.
    pub fn take_removed(&mut self) -> usize {
        let mut removed = 0;
        while let Ok(r) = self.done.try_recv() {
            match r {
                Ok(n) => removed += n,
                Err(e) => tracing::warn!("dead-node clean-up: {e}"),
            }
        }
        removed
    }

    /// Waits for the passes asked for, then stops the thread.
    pub fn finish(mut self) {
        self.requests.take();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
