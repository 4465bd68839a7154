#!/usr/bin/env bash
# A screenshot of Lichtblick's web app on an annotated log opened with its layout, with no
# display: docs/lichtblick_day_sample.jpg was made with
#   ped-annotate sample_logs/day_foxglove.mcap /tmp/day.mcap --layout /tmp/day_layout.json
#   tools/lichtblick_screenshot.sh ~/lichtblick /tmp/day.mcap /tmp/day_layout.json /tmp/shot.png 0.9
# and the left sidebar cropped off. LICHTBLICK: a checkout of
# github.com/lichtblick-suite/lichtblick (1.28) after `yarn install` and `yarn web:build:prod`
# (the app in web/.webpack); Node 20, Chromium (Debian: chromium) and that checkout's
# Playwright. The app, the log and the layout are served on 127.0.0.1 (with the range requests
# its remote-file source reads by); the page opens /?ds=remote-file&ds.url=...&layoutUrl=...,
# plays the log for PLAY_S seconds (default 1) and pauses. What the page's panels say (their
# titles, "Waiting for messages…" where one has none) is printed.
set -euo pipefail
lichtblick=$(realpath "$1") log=$(realpath "$2") layout=$(realpath "$3") shot=$(realpath -m "$4")
play_s=${5:-1}
port=${PORT:-8123}
site=$(mktemp -d)
ln -s "$lichtblick"/web/.webpack/* "$site/"
ln -s "$log" "$site/log.mcap"
ln -s "$layout" "$site/layout.json"
server=$(mktemp --suffix=.py)
cat >"$server" <<'PY'
import os
import re
import sys
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer


class Handler(SimpleHTTPRequestHandler):
    def end_headers(self) -> None:
        self.send_header("Accept-Ranges", "bytes")
        super().end_headers()

    def log_message(self, *args: object) -> None:
        pass

    def do_GET(self) -> None:
        path = self.translate_path(self.path.split("?")[0])
        asked = re.fullmatch(r"bytes=(\d+)-(\d*)", self.headers.get("Range", ""))
        if asked is None or not os.path.isfile(path):
            return super().do_GET()
        size = os.path.getsize(path)
        start = int(asked.group(1))
        end = min(int(asked.group(2) or size - 1), size - 1)
        self.send_response(206)
        self.send_header("Content-Type", self.guess_type(path))
        self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Content-Length", str(end - start + 1))
        self.end_headers()
        with open(path, "rb") as f:
            f.seek(start)
            self.wfile.write(f.read(end - start + 1))


class Server(ThreadingHTTPServer):
    def handle_error(self, request: object, client_address: object) -> None:
        pass  # the page drops requests it no longer needs (a broken pipe here)


os.chdir(sys.argv[1])
Server(("127.0.0.1", int(sys.argv[2])), Handler).serve_forever()
PY
python3 "$server" "$site" "$port" &
served=$!
trap 'kill $served; rm -rf "$site" "$server"' EXIT
sleep 1
base="http://127.0.0.1:$port"
NODE_PATH="$lichtblick/node_modules" node - "$base/?ds=remote-file&ds.url=$base/log.mcap&layoutUrl=$base/layout.json" "$shot" "$play_s" <<'JS'
const { chromium } = require("playwright");
(async () => {
  const [url, shot, playS] = process.argv.slice(2);
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
  });
  const page = await browser.newPage({ viewport: { width: 1600, height: 1000 } });
  await page.goto(url);
  const play = page.getByRole("button", { name: "Play", exact: true });
  await play.waitFor({ timeout: 60000 });
  await page.waitForTimeout(5000); // the layout and the first messages
  await play.click();
  await page.waitForTimeout(Number(playS) * 1000);
  await page.getByRole("button", { name: "Pause", exact: true }).click();
  await page.waitForTimeout(4000);
  await page.screenshot({ path: shot });
  console.log((await page.locator("body").innerText()).replace(/\n+/g, " | "));
  await browser.close();
})();
JS
