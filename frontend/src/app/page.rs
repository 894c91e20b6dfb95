//! What the root gives each page and what a page gives back, so a page makes its own calls
//! without owning the session: the session's token and the root's link, which takes the
//! page's messages (the root routes them back), and word that the gateway refused the token.

use super::{App, Msg};
use crate::net::CallError;
use std::future::Future;
use yew::html::Scope;

/// What a page works with while it handles a message.
pub(super) struct Env<'a> {
    /// The session's token; `None` on the login page and once the session has ended (a late
    /// answer can still arrive then).
    pub(super) token: Option<&'a str>,
    pub(super) link: &'a Scope<App>,
}

impl Env<'_> {
    /// Calls the gateway with the session's token, the answer coming back as a message;
    /// `false`, and no call, without a session.
    pub(super) fn call<M, F>(&self, call: impl FnOnce(String) -> F) -> bool
    where
        M: Into<Msg>,
        F: Future<Output = M> + 'static,
    {
        let Some(token) = self.token else {
            return false;
        };
        self.link.send_future(call(token.to_owned()));
        true
    }
}

/// The gateway refused the session's token (expired or revoked), with why: the root ends the
/// session and the login page says why.
pub(super) struct Ended(pub(super) String);

/// What a page's message comes to: whether to draw again, or the end of the session.
pub(super) type Update = Result<bool, Ended>;

/// A failed call, for the page to show or shrug off; a refused token ends the session instead.
pub(super) fn unless_refused(e: CallError) -> Result<CallError, Ended> {
    match e {
        CallError::Unauthorized(why) => Err(Ended(why)),
        e => Ok(e),
    }
}
