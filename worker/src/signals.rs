//! Shutdown requests: a graceful drain, then an immediate stop.
//!
//! [`Shutdown`] is what [`crate::run`] watches; [`ShutdownTrigger`] is how a caller (a test, or
//! the signal handler of [`from_signals`]) asks for it. The first SIGTERM or SIGINT asks for a
//! drain (stop leasing, finish or abandon the current job within the grace period); a second
//! one exits the process at once.

use tokio::sync::watch;

/// How far shutdown has progressed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum ShutdownLevel {
    /// Keep working.
    Running,
    /// Stop leasing; finish the current job within the grace period or abandon it.
    Drain,
    /// Stop now: cancel the current job (abandoning it if that is quick) and return.
    Immediate,
}

/// The receiving side of a shutdown request (cheap to clone).
#[derive(Clone, Debug)]
pub struct Shutdown {
    rx: watch::Receiver<ShutdownLevel>,
}

/// The sending side of a shutdown request.
#[derive(Debug)]
pub struct ShutdownTrigger {
    tx: watch::Sender<ShutdownLevel>,
}

/// A connected trigger and shutdown pair, at [`ShutdownLevel::Running`].
pub fn channel() -> (ShutdownTrigger, Shutdown) {
    let (tx, rx) = watch::channel(ShutdownLevel::Running);
    (ShutdownTrigger { tx }, Shutdown { rx })
}

impl ShutdownTrigger {
    /// Raises the level to `level` (never lowers it).
    pub fn request(&self, level: ShutdownLevel) {
        self.tx.send_if_modified(|cur| {
            if level > *cur {
                *cur = level;
                true
            } else {
                false
            }
        });
    }

    /// Asks for a graceful drain.
    pub fn drain(&self) {
        self.request(ShutdownLevel::Drain);
    }

    /// Asks for an immediate stop.
    pub fn immediate(&self) {
        self.request(ShutdownLevel::Immediate);
    }
}

impl Shutdown {
    /// A shutdown that never fires.
    pub fn never() -> Self {
        let (tx, rx) = watch::channel(ShutdownLevel::Running);
        // Keep the sender alive forever so `changed()` never errors.
        std::mem::forget(tx);
        Shutdown { rx }
    }

    /// The current level.
    pub fn level(&self) -> ShutdownLevel {
        *self.rx.borrow()
    }

    /// Waits until the level is at least `level` (forever if the trigger is dropped first).
    pub async fn reached(&mut self, level: ShutdownLevel) {
        if self.rx.wait_for(|cur| *cur >= level).await.is_err() {
            std::future::pending::<()>().await;
        }
    }
}

/// Installs SIGTERM and SIGINT handlers: the first signal requests a drain, the second exits
/// the process at once with status 130. Must be called inside a tokio runtime.
///
/// # Errors
/// If the signal handlers cannot be installed.
#[cfg(unix)]
pub fn from_signals() -> std::io::Result<Shutdown> {
    use tokio::signal::unix::{SignalKind, signal};
    let (trigger, shutdown) = channel();
    let mut term = signal(SignalKind::terminate())?;
    let mut int = signal(SignalKind::interrupt())?;
    tokio::spawn(async move {
        let mut count = 0u32;
        loop {
            tokio::select! {
                _ = term.recv() => {}
                _ = int.recv() => {}
            }
            count += 1;
            if count == 1 {
                tracing::warn!(
                    "shutdown requested: no new leases; finishing or abandoning the current job"
                );
                trigger.drain();
            } else {
                tracing::warn!("second signal: exiting now");
                std::process::exit(130);
            }
        }
    });
    Ok(shutdown)
}

/// Installs a Ctrl-C handler (non-Unix): first press drains, second exits.
///
/// # Errors
/// Never on this platform; the signature matches the Unix version.
#[cfg(not(unix))]
pub fn from_signals() -> std::io::Result<Shutdown> {
    let (trigger, shutdown) = channel();
    tokio::spawn(async move {
        let mut count = 0u32;
        while tokio::signal::ctrl_c().await.is_ok() {
            count += 1;
            if count == 1 {
                trigger.drain();
            } else {
                std::process::exit(130);
            }
        }
    });
    Ok(shutdown)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn levels_only_go_up() {
        let (t, mut s) = channel();
        assert_eq!(s.level(), ShutdownLevel::Running);
        t.immediate();
        t.drain();
        assert_eq!(s.level(), ShutdownLevel::Immediate);
        s.reached(ShutdownLevel::Drain).await;
    }

    #[tokio::test]
    async fn never_does_not_fire() {
        let mut s = Shutdown::never();
        let r = tokio::time::timeout(
            std::time::Duration::from_millis(50),
            s.reached(ShutdownLevel::Drain),
        )
        .await;
        assert!(r.is_err());
    }
}
