//! The Map preview: the cleaner's whole path over the saved map, worked out in the page.

use crate::browser::Browser;

#[derive(Clone, Copy)]
pub struct PreviewPage<'a>(pub &'a Browser);

impl PreviewPage<'_> {
    /// Waits until the path is worked out: the summary of it.
    pub async fn wait_summary(&self) -> String {
        self.0
            .until(
                "the preview's summary",
                "document.getElementById('preview-summary')",
            )
            .await;
        self.summary().await
    }

    /// Waits until the path is painted over the map.
    pub async fn wait_painted(&self) {
        self.0
            .until(
                "the preview painted",
                "document.getElementById('preview') && document.getElementById('preview').dataset.paintMs",
            )
            .await;
    }

    /// The summary: how many actions, what was tried, where the run ends.
    pub async fn summary(&self) -> String {
        self.0.text("#preview-summary").await
    }

    /// How long working the path out took, in ms, as the page notes it.
    pub async fn compute_ms(&self) -> String {
        self.0
            .data("#preview-summary", "computeMs")
            .await
            .unwrap_or_default()
    }

    /// How long painting the path took, in ms, as the page notes it.
    pub async fn paint_ms(&self) -> String {
        self.0.data("#preview", "paintMs").await.unwrap_or_default()
    }
}
