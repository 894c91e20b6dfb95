//! The login form. It says what went wrong in plain words; the parent makes the call.

use web_sys::HtmlInputElement;
use yew::prelude::*;

#[derive(Properties, PartialEq)]
pub struct Props {
    /// Why the last attempt failed, or why the session ended.
    pub error: Option<String>,
    /// A login is on its way.
    pub busy: bool,
    /// The user name (trimmed) and password, both non-empty.
    pub on_submit: Callback<(String, String)>,
    /// The user left a field empty.
    pub on_incomplete: Callback<()>,
}

/// A component, not a function: it owns its two fields.
pub struct LoginForm {
    username: NodeRef,
    password: NodeRef,
}

impl Component for LoginForm {
    type Message = ();
    type Properties = Props;

    fn create(_: &Context<Self>) -> Self {
        LoginForm {
            username: NodeRef::default(),
            password: NodeRef::default(),
        }
    }

    fn view(&self, ctx: &Context<Self>) -> Html {
        let props = ctx.props();
        let onsubmit = {
            let (username, password) = (self.username.clone(), self.password.clone());
            let (on_submit, on_incomplete) = (props.on_submit.clone(), props.on_incomplete.clone());
            Callback::from(move |e: SubmitEvent| {
                e.prevent_default();
                let (Some(user), Some(pass)) = (
                    username.cast::<HtmlInputElement>(),
                    password.cast::<HtmlInputElement>(),
                ) else {
                    return;
                };
                let (user, pass) = (user.value().trim().to_string(), pass.value());
                if user.is_empty() || pass.is_empty() {
                    on_incomplete.emit(());
                } else {
                    on_submit.emit((user, pass));
                }
            })
        };
        html! {
            <main class="login">
                <form class="card" {onsubmit}>
                    <h1>{ "ddr console" }</h1>
                    <p class="muted">{ "Log in to watch the cleaner, or to start and stop it." }</p>
                    <label for="username">{ "User name" }</label>
                    <input id="username" ref={self.username.clone()} type="text"
                        autocomplete="username" autocapitalize="none" spellcheck="false" required=true />
                    <label for="password">{ "Password" }</label>
                    <input id="password" ref={self.password.clone()} type="password"
                        autocomplete="current-password" required=true />
                    if let Some(error) = &props.error {
                        <p id="login-error" class="error" role="alert">{ error }</p>
                    }
                    <button id="login" type="submit" class="primary" disabled={props.busy}>
                        { if props.busy { "Logging in…" } else { "Log in" } }
                    </button>
                </form>
            </main>
        }
    }
}
