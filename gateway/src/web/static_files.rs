//! The built console from the static folder, and nothing outside it.
//!
//! A request path is percent-decoded and split into segments; any `..`, `.`, backslash, drive
//! letter or NUL refuses it before the file system is touched, so no spelling of a path can
//! leave the folder. Client-side routes (no file extension) get `index.html`.

use super::Web;
use axum::body::Body;
use axum::extract::State;
use axum::http::{header, HeaderValue, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The content type for a file name.
pub fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "wasm" => "application/wasm",
        "css" => "text/css; charset=utf-8",
        "json" | "map" => "application/json",
        "svg" => "image/svg+xml",
        "png" => "image/png",
        "jpg" | "jpeg" => "image/jpeg",
        "ico" => "image/x-icon",
        "webmanifest" => "application/manifest+json",
        "txt" => "text/plain; charset=utf-8",
        "woff2" => "font/woff2",
        _ => "application/octet-stream",
    }
}

/// Whether a file name carries a content hash (`app-3f9a1c2b7d.wasm`, trunk's style), so it
/// never changes and may be cached for good.
pub fn is_hashed(name: &str) -> bool {
    let stem = name.split('.').next().unwrap_or("");
    stem.rsplit_once('-')
        .is_some_and(|(_, hash)| hash.len() >= 8 && hash.bytes().all(|b| b.is_ascii_hexdigit()))
}

fn percent_decode(text: &str) -> Option<String> {
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = std::str::from_utf8(bytes.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// The file a request path names inside `root`, or `None` if it would leave it.
pub fn resolve(root: &Path, uri_path: &str) -> Option<PathBuf> {
    let decoded = percent_decode(uri_path)?;
    let mut path = root.to_path_buf();
    for segment in decoded.split('/').filter(|s| !s.is_empty()) {
        let bad = segment == "."
            || segment == ".."
            || segment.contains(['\\', '\0', ':'])
            || segment.starts_with('.');
        if bad {
            return None;
        }
        path.push(segment);
    }
    Some(path)
}

fn not_found() -> Response {
    super::errors::ApiError::NotFound("no such file".into()).into_response()
}

/// The fallback handler: a file from the static folder, or `index.html` for client routes.
pub async fn serve(
    State(web): State<Arc<Web>>,
    method: Method,
    uri: Uri,
    request_headers: axum::http::HeaderMap,
) -> Response {
    if method != Method::GET && method != Method::HEAD {
        return StatusCode::METHOD_NOT_ALLOWED.into_response();
    }
    let root = &web.config.web.static_dir;
    let Some(mut path) = resolve(root, uri.path()) else {
        return (StatusCode::BAD_REQUEST, "bad path").into_response();
    };
    let client_route = path.extension().is_none();
    let index = root.join("index.html");
    let gzip_ok = accepts_gzip(&request_headers);
    let read = tokio::task::spawn_blocking(move || {
        if !std::fs::metadata(&path).is_ok_and(|m| m.is_file()) {
            if !client_route {
                return None;
            }
            path = index;
        }
        // The console's build writes a `.gz` beside each file: send that when it may be.
        if gzip_ok {
            let mut gz = path.clone().into_os_string();
            gz.push(".gz");
            if let Ok(bytes) = std::fs::read(&gz) {
                return Some((path, bytes, true));
            }
        }
        std::fs::read(&path).ok().map(|bytes| (path, bytes, false))
    })
    .await;
    let Ok(Some((path, bytes, gzipped))) = read else {
        return not_found();
    };
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let cache = if is_hashed(name) {
        "public, max-age=31536000, immutable"
    } else {
        "no-cache"
    };
    let mut response = Response::new(if method == Method::HEAD {
        Body::empty()
    } else {
        Body::from(bytes)
    });
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(content_type(&path)),
    );
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache));
    headers.insert(header::VARY, HeaderValue::from_static("accept-encoding"));
    if gzipped {
        headers.insert(header::CONTENT_ENCODING, HeaderValue::from_static("gzip"));
    }
    response
}

/// Whether the request's `Accept-Encoding` allows gzip (and does not refuse it with `q=0`).
pub fn accepts_gzip(headers: &axum::http::HeaderMap) -> bool {
    headers
        .get_all(header::ACCEPT_ENCODING)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|item| {
            let mut parts = item.split(';');
            let coding = parts.next().unwrap_or("").trim();
            let refused = parts.any(|p| {
                p.trim()
                    .strip_prefix("q=")
                    .and_then(|q| q.trim().parse::<f32>().ok())
                    .is_some_and(|q| q == 0.0)
            });
            (coding.eq_ignore_ascii_case("gzip") || coding == "*") && !refused
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_path_leaves_the_folder() {
        let root = Path::new("/srv/static");
        assert_eq!(
            resolve(root, "/pkg/app.wasm"),
            Some(PathBuf::from("/srv/static/pkg/app.wasm"))
        );
        assert_eq!(resolve(root, "/"), Some(PathBuf::from("/srv/static")));
        for bad in [
            "/../etc/passwd",
            "/%2e%2e/etc/passwd",
            "/%2E%2E%2Fetc%2Fpasswd",
            "/a/..%2f..%2fsecret",
            "/..\\secret",
            "/%5c..%5csecret",
            "/c:/windows",
            "/.env",
            "/%zz",
            "/%00",
        ] {
            assert_eq!(resolve(root, bad), None, "{bad}");
        }
        // An absolute path after the root is just segments under it.
        assert_eq!(
            resolve(root, "//etc/passwd"),
            Some(PathBuf::from("/srv/static/etc/passwd"))
        );
    }

    #[test]
    fn gzip_only_when_the_browser_takes_it() {
        let with = |v: &'static str| {
            let mut h = axum::http::HeaderMap::new();
            h.insert(header::ACCEPT_ENCODING, HeaderValue::from_static(v));
            accepts_gzip(&h)
        };
        assert!(with("gzip, deflate, br, zstd"));
        assert!(with("br;q=1.0, GZIP;q=0.5"));
        assert!(with("*"));
        assert!(!with("br, deflate"));
        assert!(!with("gzip;q=0, br"));
        assert!(!accepts_gzip(&axum::http::HeaderMap::new()));
    }

    #[test]
    fn hashed_assets_and_types() {
        assert!(is_hashed("frontend-3f9a1c2b7d6e5f40.wasm"));
        assert!(is_hashed("app-0123abcd.js"));
        assert!(!is_hashed("index.html"));
        assert!(!is_hashed("my-app.js"));
        assert_eq!(content_type(Path::new("a.wasm")), "application/wasm");
        assert_eq!(
            content_type(Path::new("a/b.html")),
            "text/html; charset=utf-8"
        );
    }
}
