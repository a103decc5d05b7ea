#!/usr/bin/env python3
"""Throughput of crashfit workers on one PostgreSQL job store.

For each worker count (default 1 and 2): a fresh database, one API-only `crashfit serve
--workers 0`, and that many `crashfit worker --workers 1 --job-threads 1` processes; a batch of
small fits is submitted to the API and the wall time from the first submission to the last fit
done is printed, then the ratio of the two-worker time to the one-worker time.

    eval "$(.ci/postgres start)"
    cargo build --release --locked
    python3 scripts/throughput.py            # 40 fits; --fits N, --evaluations N, --bin PATH
    .ci/postgres stop

Needs CRASHFIT_TEST_DATABASE_URL (a server on which it may create databases) and psql from the
PostgreSQL binaries (/usr/lib/postgresql/*/bin).
"""

import argparse
import glob
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
import uuid

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def psql():
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/psql"))
    return found[-1] if found else "psql"


def with_database(url, name):
    head, _, _ = url.rpartition("/")
    return f"{head}/{name}"


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def http(method, url, body=None):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method, headers={"content-type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as res:
        return json.loads(res.read() or b"null")


def wait_log(path, text, limit=60):
    deadline = time.time() + limit
    while time.time() < deadline:
        with open(path) as f:
            if text in f.read():
                return
        time.sleep(0.05)
    sys.exit(f"{path}: no {text!r} within {limit} s")


def run(binary, server, workers, fits, case, logs):
    name = "crashfit_tp_" + uuid.uuid4().hex
    subprocess.run([psql(), server, "-qc", f"CREATE DATABASE {name}"], check=True)
    url = with_database(server, name)
    port = free_port()
    procs = []
    try:
        api_log = os.path.join(logs, f"api-{workers}.log")
        procs.append(subprocess.Popen(
            [binary, "serve", "--addr", f"127.0.0.1:{port}", "--workers", "0", "--queue", str(fits + 8),
             "--database-url", url], stderr=open(api_log, "w"), stdout=subprocess.DEVNULL))
        wait_log(api_log, "listening")
        for i in range(workers):
            log = os.path.join(logs, f"worker-{workers}-{i}.log")
            procs.append(subprocess.Popen(
                [binary, "worker", "--workers", "1", "--job-threads", "1", "--database-url", url],
                stderr=open(log, "w"), stdout=subprocess.DEVNULL))
            wait_log(log, "worker ready")
        base = f"http://127.0.0.1:{port}"
        started = time.monotonic()
        ids = [http("POST", f"{base}/v1/fits", case)["id"] for _ in range(fits)]
        # One list request every 100 ms, so that the watching costs the machine next to nothing.
        while True:
            time.sleep(0.1)
            items = http("GET", f"{base}/v1/fits?limit=100")["items"]
            if sum(1 for f in items if f["status"] not in ("queued", "running")) >= fits:
                break
        wall = time.monotonic() - started
        by_worker = {}
        for job_id in ids:
            fit = http("GET", f"{base}/v1/fits/{job_id}")
            if fit["status"] != "done":
                sys.exit(f"fit {job_id} ended {fit['status']}: {fit.get('detail')}")
            by_worker[fit["worker"]] = by_worker.get(fit["worker"], 0) + 1
        return wall, sorted(by_worker.values())
    finally:
        for p in procs:
            p.kill()
            p.wait()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default=os.path.join(ROOT, "target/release/crashfit"))
    ap.add_argument("--fits", type=int, default=40)
    ap.add_argument("--evaluations", type=int, default=200, help="fit.max_evaluations of each fit")
    ap.add_argument("--case", default=os.path.join(ROOT, "fixtures/fit_paper_no_steering.json"))
    ap.add_argument("--workers", default="1,2", help="worker counts to compare")
    args = ap.parse_args()
    server = os.environ.get("CRASHFIT_TEST_DATABASE_URL")
    if not server:
        sys.exit("set CRASHFIT_TEST_DATABASE_URL (eval \"$(.ci/postgres start)\")")
    with open(args.case) as f:
        case = json.load(f)
    case["fit"]["max_evaluations"] = args.evaluations
    case["fit"]["time_limit_s"] = 60.0
    logs = tempfile.mkdtemp(prefix="crashfit-throughput.")
    walls = {}
    for workers in [int(w) for w in args.workers.split(",")]:
        wall, split = run(args.bin, server, workers, args.fits, case, logs)
        walls[workers] = wall
        print(f"{workers} worker(s): {args.fits} fits in {wall:.2f} s "
              f"({wall / args.fits * 1e3:.0f} ms a fit; fits per worker {split})")
    if 1 in walls and 2 in walls:
        print(f"ratio 2 workers / 1 worker: {walls[2] / walls[1]:.3f}")
    print(f"logs in {logs}")


if __name__ == "__main__":
    main()
