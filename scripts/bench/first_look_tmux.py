#!/usr/bin/env python3
"""Time from `surgemark open FILE` to plots with data (the first look) and to the whole recording, in tmux
(docs/benchmarks.md, "First look at a long recording"). Needs tmux and target/release/surgemark."""
import subprocess, time, sys
f = sys.argv[1]
subprocess.run(["tmux", "kill-session", "-t", "fl"], stderr=subprocess.DEVNULL)
t0 = time.time()
subprocess.run(["tmux", "new-session", "-d", "-s", "fl", "-x", "200", "-y", "60", f"/work/main/target/release/surgemark open {f}"])
first_data = None; whole = None; status_first = ""
while time.time() - t0 < 60:
    out = subprocess.run(["tmux", "capture-pane", "-p", "-t", "fl"], capture_output=True, text=True).stdout
    braille = sum(1 for c in out if 0x2801 <= ord(c) <= 0x28FF)
    if first_data is None and braille > 50:
        first_data = time.time() - t0
        status_first = [l for l in out.splitlines() if "loading" in l][:1]
    if first_data is not None and "loading" not in out:
        whole = time.time() - t0
        break
    time.sleep(0.02)
print(f"plots with data after {first_data:.2f} s; status then: {status_first}; whole recording in after {whole}")
subprocess.run(["tmux", "send-keys", "-t", "fl", "q"])
time.sleep(0.5)
subprocess.run(["tmux", "kill-session", "-t", "fl"], stderr=subprocess.DEVNULL)
