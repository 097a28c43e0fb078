"""A Label Studio server on localhost for the scripts of this folder: install it in a venv, start it, talk to its
REST API, stop it.

    with LabelStudio(venv="/tmp/lsvenv", work="/tmp/ls_real", port=8089) as ls:
        pid = ls.create_project("surgemark", open("config.xml").read())

Label Studio 1.23.2 from pip, with `sentry-sdk<3` (3.x breaks its start). It is started with
`--enable-legacy-api-token`: without it the token of `--user-token` is not accepted by the API (401). Local-file
serving is on, rooted at `work`, so tasks can load their CSVs from `/data/local-files/?d=<path under work>`.
Only the standard library is used here, so the scripts run with any Python 3.9+.
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request

LS_VERSION = "1.23.2"
USER = "admin@example.com"
PASSWORD = "surgemark-fixtures"
TOKEN = "5f0c3a6e1b2d4c8e9a7b6c5d4e3f2a1b0c9d8e7f"


def ensure_venv(venv):
    """Create `venv` with Label Studio (and Selenium, for the end-to-end test) unless it has them already."""
    py = os.path.join(venv, "bin", "python")
    if not os.path.exists(os.path.join(venv, "bin", "label-studio")):
        subprocess.run([sys.executable, "-m", "venv", venv], check=True)
        subprocess.run([py, "-m", "pip", "install", "-q", f"label-studio=={LS_VERSION}", "sentry-sdk<3"],
                       check=True)
    return py


class LabelStudio:
    def __init__(self, venv, work, port=8089):
        self.venv, self.work, self.port = venv, os.path.abspath(work), port
        self.url = f"http://localhost:{port}"
        self.proc = None

    def __enter__(self):
        ensure_venv(self.venv)
        # A fresh database each time, so that project, task and annotation ids start at 1.
        shutil.rmtree(os.path.join(self.work, "lsdata"), ignore_errors=True)
        os.makedirs(os.path.join(self.work, "lsdata"))
        env = dict(os.environ)
        env.update({
            "LABEL_STUDIO_BASE_DATA_DIR": os.path.join(self.work, "lsdata"),
            "LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED": "true",
            "LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT": self.work,
            "SENTRY_DSN": "",
            "FRONTEND_SENTRY_DSN": "",
        })
        self.log = open(os.path.join(self.work, "label-studio.log"), "w")
        self.proc = subprocess.Popen(
            [os.path.join(self.venv, "bin", "label-studio"), "start", "--no-browser", "--host", "localhost",
             "--port", str(self.port), "--username", USER, "--password", PASSWORD, "--user-token", TOKEN,
             "--enable-legacy-api-token"],
            env=env, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.time() + 300
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"label-studio exited with {self.proc.returncode}; see {self.log.name}")
            try:
                self.api("GET", "/api/projects")
                break
            except (urllib.error.URLError, ConnectionError, OSError):
                if time.time() > deadline:
                    raise RuntimeError(f"label-studio did not answer within 300 s; see {self.log.name}")
                time.sleep(2)
        return self

    def __exit__(self, *exc):
        # Stop the server and the processes it started (its own session).
        if self.proc and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self.log.close()
        return False

    def raw(self, method, path, body=None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method)
        req.add_header("Authorization", f"Token {TOKEN}")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        try:
            with urllib.request.urlopen(req, timeout=120) as r:
                return r.read()
        except urllib.error.HTTPError as e:
            raise RuntimeError(f"{method} {path}: HTTP {e.code}: {e.read()[:2000]!r}") from None

    def api(self, method, path, body=None):
        text = self.raw(method, path, body)
        return json.loads(text) if text else None

    def create_project(self, title, config):
        return self.api("POST", "/api/projects", {"title": title, "label_config": config})["id"]

    def add_local_storage(self, project, path):
        """A local-files storage of `path`: Label Studio serves /data/local-files/ only under one."""
        return self.api("POST", "/api/storages/localfiles", {
            "project": project, "path": os.path.abspath(path), "use_blob_urls": False,
            "title": "surgemark CSVs", "regex_filter": ""})

    def import_tasks(self, project, tasks):
        return self.api("POST", f"/api/projects/{project}/import", tasks)

    def tasks(self, project):
        """The project's tasks with their annotations, by inner order."""
        out, page = [], 1
        while True:
            r = self.api("GET", f"/api/tasks?project={project}&page={page}&page_size=100&fields=all")
            batch = r["tasks"] if isinstance(r, dict) else r
            out.extend(batch)
            if len(batch) < 100:
                return out
            page += 1
