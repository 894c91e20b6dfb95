//! The login form: logging in, and the refusals it puts in words.

use crate::browser::Browser;
use crate::harness::User;
use crate::live::LivePage;

/// What the form says to a wrong user name or password.
pub const WRONG_PASSWORD: &str = "Wrong user name or password.";

#[derive(Clone, Copy)]
pub struct LoginPage<'a>(pub &'a Browser);

impl<'a> LoginPage<'a> {
    /// Types `name` and `password` into the form and submits it.
    async fn submit(&self, name: &str, password: &str) {
        self.0.fill("#username", name).await;
        self.0.fill("#password", password).await;
        self.0.click("#login").await;
    }

    /// Logs in as `user`: the live page, once its map is there.
    pub async fn log_in(&self, user: User) -> LivePage<'a> {
        self.submit(user.name, user.password).await;
        self.0
            .until("the map", "document.getElementById('map')")
            .await;
        LivePage(self.0)
    }

    /// Submits `name` and `password` and waits for the gateway's answer to be refused (submitting
    /// clears the last error at once; the answer brings the next one): its words.
    pub async fn refused(&self, name: &str, password: &str) -> String {
        self.submit(name, password).await;
        self.0
            .until(
                "the login to be refused",
                "!document.getElementById('login').disabled && document.getElementById('login-error')",
            )
            .await;
        self.error().await
    }

    /// Waits for the form to be back with an error, as when the session's token is refused.
    pub async fn wait_error(&self) {
        self.0
            .until(
                "the login with an error",
                "document.getElementById('login-error')",
            )
            .await;
    }

    async fn error(&self) -> String {
        self.0.text("#login-error").await
    }
}
