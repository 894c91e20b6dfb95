//! The users as the running gateway holds them: the file, reread when it changes (or on
//! SIGHUP), so a removed user or a changed password or role counts at once.

use super::{Users, UsersError};
use std::path::PathBuf;
use std::sync::Arc;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

/// The users as the running gateway knows them: the file, reread whenever it changes.
pub struct LiveUsers {
    current: watch::Sender<Arc<Users>>,
}

impl LiveUsers {
    pub(crate) fn new(users: Users) -> LiveUsers {
        LiveUsers {
            current: watch::Sender::new(Arc::new(users)),
        }
    }

    /// The users now.
    pub fn current(&self) -> Arc<Users> {
        self.current.borrow().clone()
    }

    /// Told of every change, to check open WebSockets again.
    pub(crate) fn subscribe(&self) -> watch::Receiver<Arc<Users>> {
        self.current.subscribe()
    }

    /// Rereads the file. A file that cannot be read or parsed keeps the users as they were
    /// (an edit by hand may be half done) and is reported.
    pub(crate) fn reload(&self) -> Result<(), UsersError> {
        let fresh = self.current().reread()?;
        self.current.send_if_modified(|users| {
            if users.users == fresh.users {
                return false;
            }
            tracing::info!(users = fresh.users.len(), "the users file changed");
            *users = Arc::new(fresh);
            true
        });
        Ok(())
    }

    fn reload_logged(&self) {
        if let Err(e) = self.reload() {
            tracing::warn!("kept the users as they were: {e}");
        }
    }

    /// Rereads the file whenever it changes (watching its folder, since saving renames a new
    /// file over it) and on SIGHUP, until `stop`.
    pub(crate) fn watch(self: Arc<Self>, stop: CancellationToken) {
        let path = self.current().path.clone();
        let folder = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        let name = path.file_name().map(|n| n.to_owned());
        let (changed, mut changes) = tokio::sync::mpsc::channel::<()>(1);
        let watcher = {
            use notify::Watcher;
            let handler = move |event: notify::Result<notify::Event>| {
                let ours = event.is_ok_and(|event| {
                    event.paths.iter().any(|p| p.file_name() == name.as_deref())
                });
                if ours {
                    // Full: a reload is already due, which will see this change too.
                    changed.try_send(()).ok();
                }
            };
            notify::recommended_watcher(handler).and_then(|mut watcher| {
                watcher.watch(&folder, notify::RecursiveMode::NonRecursive)?;
                Ok(watcher)
            })
        };
        let watcher = match watcher {
            Ok(watcher) => Some(watcher),
            Err(e) => {
                tracing::warn!(folder = %folder.display(), "cannot watch the users file; reload it with SIGHUP: {e}");
                None
            }
        };
        tokio::spawn(async move {
            let _watcher = watcher;
            #[cfg(unix)]
            let mut hangups =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()).ok();
            loop {
                #[cfg(unix)]
                let hangup = async {
                    match hangups.as_mut() {
                        Some(h) => h.recv().await,
                        None => std::future::pending().await,
                    }
                };
                #[cfg(not(unix))]
                let hangup = std::future::pending::<Option<()>>();
                tokio::select! {
                    _ = stop.cancelled() => break,
                    Some(()) = changes.recv() => {}
                    Some(()) = hangup => tracing::info!("SIGHUP: rereading the users file"),
                }
                let users = self.clone();
                tokio::task::spawn_blocking(move || users.reload_logged())
                    .await
                    .ok();
            }
        });
    }
}
