//! The built console from the static folder, and nothing outside it.
//!
//! tower-http's [`ServeDir`] does the serving: the `.gz` copy the console's build writes beside
//! each file to browsers that take gzip, `304 Not Modified`, ranges, `HEAD`, `405` for other
//! methods, and paths that cannot leave the folder. Around it: a stricter path check (no
//! hidden files, no Windows spellings, answered `400` before the file system is touched), the
//! console's `index.html` for client-side routes (no file extension), and cache headers:
//! content-hashed names never change, so they are cached for good; everything else is checked
//! again every time. A symbolic link that leads out of the folder is answered `404`: the
//! folder's files are what is served, not whatever they point at; client routes too, which
//! serve `index.html` only when it stays inside. A segment longer than a file name can be is
//! `404`, answered before the file system (which would fail with an error, not "no such file").

use super::errors::ApiError;
use axum::extract::Request;
use axum::handler::HandlerWithoutStateExt;
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::Router;
use percent_encoding::percent_decode_str;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tower::ServiceExt;
use tower_http::services::{ServeDir, ServeFile};

/// The console's files under `root`, as a router to fall back on after the API's routes.
pub(crate) fn service(root: &Path) -> Router {
    // Resolved once: a link is judged by where it leads against where the folder really is.
    let real_root = Arc::new(std::fs::canonicalize(root).unwrap_or_else(|_| root.to_owned()));
    let index = ServeFile::new(root.join("index.html")).precompressed_gzip();
    let index_root = (Arc::new(root.to_owned()), real_root.clone());
    let client_route = move |request: Request| {
        let index = index.clone();
        let (root, real_root) = index_root.clone();
        async move {
            if Path::new(request.uri().path()).extension().is_some() {
                return ApiError::NotFound("no such file".into()).into_response();
            }
            // The same rule as for the files: an index.html that leads out is not served.
            if !stays_inside(&root, &real_root, "/index.html").await {
                return ApiError::NotFound("no such file".into()).into_response();
            }
            match index.oneshot(request).await {
                Ok(response) => response.into_response(),
                Err(never) => match never {},
            }
        }
    };
    let files = ServeDir::new(root)
        .precompressed_gzip()
        .fallback(client_route.into_service());
    let root = Arc::new(root.to_owned());
    Router::new()
        .fallback_service(files)
        .layer(middleware::from_fn(cache_headers))
        .layer(middleware::from_fn(move |request: Request, next: Next| {
            let (root, real_root) = (root.clone(), real_root.clone());
            async move {
                if stays_inside(&root, &real_root, request.uri().path()).await {
                    next.run(request).await
                } else {
                    ApiError::NotFound("no such file".into()).into_response()
                }
            }
        }))
        .layer(middleware::from_fn(confined))
}

/// Whether what `ServeDir` would open for `uri_path` (the file, its `.gz` copy, a folder's
/// `index.html`) resolves, through any links, to somewhere inside `real_root`. A path that
/// does not exist stays inside: there is nothing to follow.
async fn stays_inside(root: &Path, real_root: &Path, uri_path: &str) -> bool {
    let Ok(decoded) = percent_decode_str(uri_path).decode_utf8() else {
        return false;
    };
    let mut target = root.to_path_buf();
    target.extend(decoded.split('/').filter(|s| !s.is_empty()));
    let mut gz = target.clone().into_os_string();
    gz.push(".gz");
    for candidate in [target.clone(), PathBuf::from(gz), target.join("index.html")] {
        if let Ok(real) = tokio::fs::canonicalize(&candidate).await {
            if !real.starts_with(real_root) {
                tracing::warn!(path = %uri_path.escape_debug(), "refused a link out of the static folder");
                return false;
            }
        }
    }
    true
}

/// Refuses, with `400`, a path with a hidden, `.` or `..` segment, a backslash, a drive
/// letter or a NUL, however it is percent-encoded. `ServeDir` would not leave the folder for
/// most of these either; this answers them plainly and keeps dotfiles private.
async fn confined(request: Request, next: Next) -> Response {
    let path = request.uri().path();
    if !is_confined(path) {
        (StatusCode::BAD_REQUEST, "bad path").into_response()
    } else if !fits_a_file_name(path) {
        // The file system could not open it (ENAMETOOLONG), so there is no such file.
        ApiError::NotFound("no such file".into()).into_response()
    } else {
        next.run(request).await
    }
}

/// The longest file name a file system takes, in bytes.
const NAME_MAX: usize = 255;

/// Whether every segment of a (confined) path fits in a file name.
pub(crate) fn fits_a_file_name(uri_path: &str) -> bool {
    percent_decode_str(uri_path)
        .decode_utf8()
        .is_ok_and(|decoded| decoded.split('/').all(|segment| segment.len() <= NAME_MAX))
}

/// Whether a request path names something inside the folder and not hidden.
pub(crate) fn is_confined(uri_path: &str) -> bool {
    let Ok(decoded) = percent_decode_str(uri_path).decode_utf8() else {
        return false;
    };
    decoded
        .split('/')
        .filter(|s| !s.is_empty())
        .all(|segment| !segment.starts_with('.') && !segment.contains(['\\', '\0', ':']))
}

/// Cache headers by name: a content-hashed file for a year, anything else (`index.html`, the
/// client routes) revalidated on every load, so a new build is picked up at once.
async fn cache_headers(request: Request, next: Next) -> Response {
    let name = request
        .uri()
        .path()
        .rsplit('/')
        .next()
        .unwrap_or_default()
        .to_owned();
    let mut response = next.run(request).await;
    let served = response.status().is_success() || response.status() == StatusCode::NOT_MODIFIED;
    if served {
        let cache = if is_hashed(&name) {
            "public, max-age=31536000, immutable"
        } else {
            "no-cache"
        };
        let headers = response.headers_mut();
        headers.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache));
        // The gzip copy and the file itself are two variants of one URL.
        headers.insert(header::VARY, HeaderValue::from_static("accept-encoding"));
    }
    response
}

/// Whether a file name carries a content hash (`console-3f9a1c2b7d6e5f40.wasm`, or trunk's
/// `app-3f9a1c2b.js`), so it never changes and may be cached for good.
pub(crate) fn is_hashed(name: &str) -> bool {
    let stem = name.split('.').next().unwrap_or("");
    stem.rsplit_once('-')
        .is_some_and(|(_, hash)| hash.len() >= 8 && hash.bytes().all(|b| b.is_ascii_hexdigit()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_path_leaves_the_folder_or_shows_a_hidden_file() {
        for good in [
            "/",
            "/pkg/app.wasm",
            "//etc/passwd",
            "/runs/latest",
            "/a%20b.js",
        ] {
            assert!(is_confined(good), "{good}");
        }
        for bad in [
            "/../etc/passwd",
            "/%2e%2e/etc/passwd",
            "/%2E%2E%2Fetc%2Fpasswd",
            "/a/..%2f..%2fsecret",
            "/./index.html",
            "/..\\secret",
            "/%5c..%5csecret",
            "/c:/windows",
            "/.env",
            "/pkg/%2egit/config",
            "/%00",
            "/%ff",
        ] {
            assert!(!is_confined(bad), "{bad}");
        }
    }

    #[test]
    fn a_segment_too_long_for_a_file_name_is_no_file() {
        assert!(fits_a_file_name(&format!("/{}", "a".repeat(255))));
        assert!(!fits_a_file_name(&format!("/{}", "a".repeat(256))));
        assert!(!fits_a_file_name(&format!("/x/{}/y", "%41".repeat(256))));
    }

    #[test]
    fn hashed_names_are_cached_for_good() {
        assert!(is_hashed("console-3f9a1c2b7d6e5f40.wasm"));
        assert!(is_hashed("app-0123abcd.js"));
        assert!(is_hashed("style-0123abcd0123abcd.css.gz"));
        assert!(!is_hashed("index.html"));
        assert!(!is_hashed("my-app.js"));
        assert!(!is_hashed(""));
    }
}
