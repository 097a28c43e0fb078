#!/usr/bin/env python3
"""Opt-in end-to-end test: open every task of a `surgemark export labelstudio` project in Label Studio's real
labelling screen, in headless Chromium, and fail on a console error or a screen without curves.

    apt-get install chromium chromium-driver          # Debian packages: /usr/bin/chromium, /usr/bin/chromedriver
    python3 scripts/labelstudio/e2e_labelling_screen.py --surgemark target/debug/surgemark \
        [--export DIR] [--venv /tmp/lsvenv] [--work /tmp/ls_e2e] [--port 8090] [--screenshots DIR]

Not part of `cargo test` (it needs Label Studio, a browser and minutes). Without --export it exports the sessions
of make_real_exports.py (SESSIONS) with `surgemark export labelstudio`; with --export it uses a folder of
config.xml, tasks.json and CSVs made by it (e.g. one `channels-<k>/` of --split-by-channels). It installs Label
Studio and Selenium into the venv, starts Label Studio on localhost (lsserver.py), creates the project with the
config, a local-files storage of the CSVs, imports the tasks, logs in in Chromium and opens each task
(`/projects/<id>/data?task=<task id>`). A task passes when, within 90 s, the time-series view has drawn at least
one curve per config channel (an svg path of the htx-timeseries-channel elements) and the browser console has no
error (level SEVERE). Exit status 1 when any task fails; the console lines and a screenshot of each task are
written to --screenshots (default WORK/screens).
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from lsserver import PASSWORD, USER, LabelStudio, ensure_venv  # noqa: E402
from make_real_exports import REPO, SESSIONS  # noqa: E402

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1600,1000"]

# Curves drawn per channel: LSF draws each Channel as an svg inside .htx-timeseries-channel with a line path.
COUNT_CURVES = """
const chans = document.querySelectorAll('.htx-timeseries-channel');
let drawn = 0;
chans.forEach(c => { if ([...c.querySelectorAll('path')].some(p => (p.getAttribute('d') || '').length > 200)) drawn++; });
return [chans.length, drawn, document.body.innerText.length];
"""


def export(surgemark, work):
    ds = os.path.join(work, "dataset")
    shutil.rmtree(ds, ignore_errors=True)
    os.makedirs(ds)
    for s in SESSIONS:
        for ext in (".mcap", ".simulator.annotation.json"):
            shutil.copy(os.path.join(REPO, "sample_sessions", s + ext), ds)
    exp = os.path.join(work, "export")
    shutil.rmtree(exp, ignore_errors=True)
    subprocess.run([surgemark, "export", "labelstudio", ds, "--out", exp, "--csv-url",
                    "/data/local-files/?d=export/"], check=True)
    return exp


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--surgemark", help="the surgemark binary (needed without --export)")
    ap.add_argument("--export", help="a folder written by `surgemark export labelstudio`, under --work")
    ap.add_argument("--venv", default="/tmp/lsvenv")
    ap.add_argument("--work", default="/tmp/ls_e2e")
    ap.add_argument("--port", type=int, default=8090)
    ap.add_argument("--screenshots")
    ap.add_argument("--timeout", type=float, default=90.0)
    args = ap.parse_args()
    work = os.path.abspath(args.work)
    os.makedirs(work, exist_ok=True)
    py = ensure_venv(args.venv)
    subprocess.run([py, "-m", "pip", "install", "-q", "selenium"], check=True)
    if args.export:
        exp = os.path.abspath(args.export)
    elif args.surgemark:
        exp = export(os.path.abspath(args.surgemark), work)
    else:
        sys.exit("give --surgemark or --export")
    if not exp.startswith(work + os.sep):
        sys.exit(f"--export {exp} must lie under --work {work} (Label Studio serves local files under it)")
    rel = os.path.relpath(exp, work)
    config = open(os.path.join(exp, "config.xml")).read()
    channels = [c.get("column") for c in ET.fromstring(config).iter("Channel")]
    tasks = json.load(open(os.path.join(exp, "tasks.json")))
    for t in tasks:  # the CSVs as Label Studio serves them from this work folder
        t["data"]["csv"] = f"/data/local-files/?d={rel}/" + os.path.basename(t["data"]["csv"].split("/")[-1])
    shots = os.path.abspath(args.screenshots or os.path.join(work, "screens"))
    os.makedirs(shots, exist_ok=True)

    # Import here: selenium is installed in the venv, which may not be the Python running this script.
    sys.path.insert(0, subprocess.run([py, "-c", "import selenium, os; print(os.path.dirname(os.path.dirname("
                                        "selenium.__file__)))"], check=True, capture_output=True,
                                       text=True).stdout.strip())
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By

    failures = 0
    with LabelStudio(args.venv, work, args.port) as ls:
        project = ls.create_project("surgemark e2e", config)
        ls.add_local_storage(project, exp)
        ls.import_tasks(project, tasks)
        profile = tempfile.mkdtemp(prefix="surgemark-chromium-")
        opts = webdriver.ChromeOptions()
        opts.binary_location = "/usr/bin/chromium"
        for f in CHROMIUM_FLAGS + [f"--user-data-dir={profile}"]:
            opts.add_argument(f)
        opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
        driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
        try:
            driver.get(ls.url + "/user/login/")
            driver.find_element(By.NAME, "email").send_keys(USER)
            driver.find_element(By.NAME, "password").send_keys(PASSWORD)
            driver.find_element(By.CSS_SELECTOR, "form button, form [type=submit]").click()
            time.sleep(3)
            driver.get_log("browser")  # the login page's messages are not the labelling screen's
            for t in ls.tasks(project):
                sid = t["data"]["session_id"]
                driver.get(f"{ls.url}/projects/{project}/data?task={t['id']}")
                deadline = time.time() + args.timeout
                chans = drawn = 0
                while time.time() < deadline:
                    chans, drawn, _ = driver.execute_script(COUNT_CURVES)
                    if chans and drawn >= len(channels):
                        break
                    time.sleep(2)
                time.sleep(3)  # let late errors of the drawing arrive
                logs = driver.get_log("browser")
                errors = [e for e in logs if e["level"] == "SEVERE"]
                driver.save_screenshot(os.path.join(shots, f"{sid}.png"))
                with open(os.path.join(shots, f"{sid}.console.txt"), "w") as f:
                    for e in logs:
                        f.write(f"{e['level']} {e['message']}\n")
                ok = not errors and chans > 0 and drawn >= len(channels)
                failures += not ok
                print(f"{'ok  ' if ok else 'FAIL'} task {t['id']} {sid}: {drawn} of {len(channels)} channels "
                      f"drawn ({chans} channel elements), {len(errors)} console error(s)")
                for e in errors[:5]:
                    print(f"      {e['message'][:300]}")
        finally:
            driver.quit()
            shutil.rmtree(profile, ignore_errors=True)
    print(f"{failures} task(s) failed; screenshots and console logs in {shots}")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
