//! What the console draws, one part per file. Only what owns something is a Yew component:
//! the login form (its two fields) and the map canvas ([`crate::canvas`], which paints after
//! rendering). The rest are functions from what they show to markup, because every component
//! type costs the bundle about a kilobyte and these own nothing. The state goes down by
//! reference (the canvas gets its map and plan); what the user does goes back through
//! callbacks; the session, the socket and the REST calls stay in [`crate::app::App`] and its pages.

pub mod banner;
pub mod conditions;
pub mod dashboard;
pub mod events;
pub mod history;
pub mod legend;
pub mod login;
pub mod preview;
pub mod replay;
pub mod run_card;
pub mod site;
pub mod top_bar;

/// The views of a logged-in console.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tab {
    Live,
    Preview,
    /// The runs recorded, and a run's replay.
    History,
}
