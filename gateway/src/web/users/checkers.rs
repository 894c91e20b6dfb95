//! Password checks on a few threads of their own: a login flood costs a bounded amount of
//! memory and leaves the runtime's threads free.

use super::{User, Users};
use std::sync::Arc;

/// Password checks on a few threads of their own, at most one each at a time. argon2id takes
/// ~19 MiB per check; on threads of tokio's blocking pool (up to 512 of them) the allocator
/// keeps such a block per thread, so a login flood would leave hundreds of MiB behind. Here
/// it keeps at most one per checker.
pub(crate) struct Checkers {
    general: Pool,
    /// One checker kept for logins from trusted devices (`web::devices`), so a flood of
    /// guesses that keeps the others busy cannot keep the people who belong out.
    trusted: Pool,
}

/// Checker threads fed from one queue, with as many places.
struct Pool {
    slots: Arc<tokio::sync::Semaphore>,
    jobs: std::sync::mpsc::Sender<Box<dyn FnOnce() + Send>>,
}

impl Pool {
    fn start(name: &str, count: usize) -> std::io::Result<Pool> {
        let (jobs, queue) = std::sync::mpsc::channel::<Box<dyn FnOnce() + Send>>();
        let queue = Arc::new(std::sync::Mutex::new(queue));
        for i in 0..count {
            let queue = queue.clone();
            std::thread::Builder::new()
                .name(format!("{name}-{i}"))
                .spawn(move || loop {
                    let job = match queue.lock() {
                        Ok(queue) => queue.recv(),
                        Err(_) => return,
                    };
                    match job {
                        Ok(job) => job(),
                        Err(_) => return,
                    }
                })?;
        }
        Ok(Pool {
            slots: Arc::new(tokio::sync::Semaphore::new(count)),
            jobs,
        })
    }
}

impl Checkers {
    /// `count` checker threads (at least one), and one more for trusted devices.
    pub(crate) fn start(count: usize) -> std::io::Result<Checkers> {
        give_big_blocks_back();
        Ok(Checkers {
            general: Pool::start("password-check", count.max(1))?,
            trusted: Pool::start("password-check-trusted", 1)?,
        })
    }

    /// Checks `password` for `name` against `users` once a checker is free, if one is within
    /// `wait`; [`NotChecked`] if none was. A login from a `trusted` device waits for the
    /// trusted checker, or a general one, whichever is free first.
    pub(crate) async fn check(
        &self,
        users: Arc<Users>,
        name: String,
        password: String,
        wait: std::time::Duration,
        trusted: bool,
    ) -> Result<Option<User>, NotChecked> {
        let acquire = |pool: &Pool| pool.slots.clone().acquire_owned();
        let (slot, pool) = tokio::time::timeout(wait, async {
            if trusted {
                tokio::select! {
                    slot = acquire(&self.trusted) => (slot, &self.trusted),
                    slot = acquire(&self.general) => (slot, &self.general),
                }
            } else {
                (acquire(&self.general).await, &self.general)
            }
        })
        .await
        .map_err(|_| NotChecked)?;
        let slot = slot.map_err(|_| NotChecked)?;
        let (done, result) = tokio::sync::oneshot::channel();
        let job = Box::new(move || {
            let _slot = slot;
            done.send(users.authenticate(&name, &password).cloned())
                .ok();
        });
        pool.jobs.send(job).map_err(|_| NotChecked)?;
        // The check runs to its end even if this login is given up meanwhile.
        result.await.map_err(|_| NotChecked)
    }
}

/// glibc serves a big block from its heap, and keeps it there after it is freed, once a block of
/// that size has been freed before (its mmap threshold grows with every such free, up to
/// 32 MiB). Each argon2 check's ~19 MiB would so stay resident per thread that ran one: a fixed
/// threshold maps every big block on its own and unmaps it when it is freed.
fn give_big_blocks_back() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets a tuning parameter of the allocator; any value is allowed.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 128 * 1024);
    }
}

/// No checker was free in time (or they are gone): the password was not checked.
#[derive(Debug)]
pub(crate) struct NotChecked;
