// The console's service worker: it keeps the console's own files (the shell) so the console
// opens without the network, and says plainly then that the gateway cannot be reached. It never
// touches the API or the live socket: what they say is true only now, from the gateway.
//
// `cargo xtask console` writes the build's file list and version in place of the markers.
const VERSION = "__VERSION__";
const SHELL = __SHELL__;
const CACHE = `ddr-shell-${VERSION}`;

self.addEventListener("install", (event) => {
  event.waitUntil(
    caches.open(CACHE).then((cache) => cache.addAll(SHELL)).then(() => self.skipWaiting()),
  );
});

self.addEventListener("activate", (event) => {
  // An older build's files are of no use once this one is in place.
  event.waitUntil(
    caches
      .keys()
      .then((keys) =>
        Promise.all(
          keys
            .filter((key) => key.startsWith("ddr-shell-") && key !== CACHE)
            .map((key) => caches.delete(key)),
        ),
      )
      .then(() => self.clients.claim()),
  );
});

self.addEventListener("fetch", (event) => {
  const request = event.request;
  const url = new URL(request.url);
  if (request.method !== "GET" || url.origin !== self.location.origin) {
    return;
  }
  if (request.mode === "navigate") {
    // The page from the network first, so a new build shows at once; the kept one offline.
    event.respondWith(fetch(request).catch(() => caches.match("/", { cacheName: CACHE })));
    return;
  }
  // Only the shell's own files; everything else (the API above all) goes to the network.
  if (SHELL.includes(url.pathname)) {
    event.respondWith(
      caches.match(request, { cacheName: CACHE }).then((kept) => kept || fetch(request)),
    );
  }
});
