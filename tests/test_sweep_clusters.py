"""Sweeps on clusters: a TLS cluster on localhost, the TLS options' errors, the warning for
plain tcp:// beyond this machine, and local clusters that close without a worker's traceback."""

from __future__ import annotations

import asyncio
import datetime
import ipaddress
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from morphsim.cli import main
from morphsim.sweep.runner import read_table, run_sweep
from morphsim.sweep.security import cluster_security, unencrypted_warning
from morphsim.sweep.spec import parse_sweep

SPEC = Path(__file__).resolve().parents[1] / "scenarios" / "sweeps" / "robustness.toml"
SHORT = {
    "name": "short",
    "controllers": ["hinf"],
    "experiment": {"stop_time_s": 4.0},
    "schedule": {"start_time_s": 1.0, "duration_s": 2.0},
    "sampling": {"method": "grid"},
    "axes": {"delta_CM": {"values": [-0.1, 0.1]}},
}
SHORT_TOML = """name = "short"
controllers = ["hinf"]
[experiment]
stop_time_s = 4.0
[schedule]
start_time_s = 1.0
duration_s = 2.0
[sampling]
method = "grid"
[axes]
delta_CM = { values = [-0.1, 0.1] }
"""
#: What a worker prints when its heartbeat fails, and any traceback at all.
NOISE = ("Traceback", "Failed to communicate")


def _certificates(folder: Path, tag: str) -> dict[str, Path]:
    """A CA and a certificate it signed (for 127.0.0.1 and localhost) with its key, as PEM
    files ``tag-ca.pem``, ``tag-cert.pem``, ``tag-key.pem`` in ``folder``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)

    def signed(subject: str, key, issuer: x509.Name, issuer_key, ca: bool) -> x509.Certificate:
        builder = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
            .issuer_name(issuer)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        )
        if not ca:
            names = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
            builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
        return builder.sign(issuer_key, hashes.SHA256())

    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{tag} CA")])
    ca = signed(f"{tag} CA", ca_key, ca_name, ca_key, ca=True)
    cert = signed(f"{tag} dask", key, ca_name, ca_key, ca=False)
    files = {name: folder / f"{tag}-{name}.pem" for name in ("ca", "cert", "key")}
    files["ca"].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    files["cert"].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    files["key"].write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                               serialization.PrivateFormat.PKCS8,
                                               serialization.NoEncryption()))  # fmt: skip
    return files


def _tls_options(files: dict[str, Path]) -> list[str]:
    return ["--tls-ca-file", str(files["ca"]), "--tls-cert", str(files["cert"]),
            "--tls-key", str(files["key"])]  # fmt: skip


def _stop(procs: list[subprocess.Popen]) -> None:
    """Workers first, each waited for, then the scheduler: a scheduler that closes under its
    workers meets their heartbeats."""
    for p in procs:
        p.terminate()
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def test_a_sweep_runs_on_a_tls_cluster_and_a_stranger_is_refused(fmu_dir, tmp_path, capfd):
    """``dask scheduler`` and ``dask worker`` over TLS on 127.0.0.1, certificates of a CA made
    here: ``morphsim sweep --scheduler tls://... --tls-*`` runs a two-sample batch sweep (its
    FMU validation runs too) and the worker prints no traceback; a client whose certificate
    another CA signed, and one that does not trust the scheduler's, get one line each."""
    dask = shutil.which("dask") or pytest.fail("the dask command line (distributed) is missing")
    good, stranger = _certificates(tmp_path, "good"), _certificates(tmp_path, "stranger")
    scheduler_file, logs = tmp_path / "scheduler.json", tmp_path / "logs"
    logs.mkdir()
    spec = tmp_path / "short.toml"
    spec.write_text(SHORT_TOML)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs: list[subprocess.Popen] = []
    try:
        with open(logs / "scheduler.log", "w") as log:
            procs.append(subprocess.Popen(
                [dask, "scheduler", *_tls_options(good), "--host", "127.0.0.1", "--port", "0",
                 "--no-dashboard", "--scheduler-file", str(scheduler_file)],
                env=env, stdout=subprocess.DEVNULL, stderr=log))  # fmt: skip
        deadline = time.monotonic() + 60
        while not scheduler_file.is_file() and time.monotonic() < deadline:
            assert procs[0].poll() is None, (logs / "scheduler.log").read_text()
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tls://127.0.0.1:")
        with open(logs / "worker.log", "w") as log:
            procs.insert(0, subprocess.Popen(
                [dask, "worker", address, *_tls_options(good), "--nthreads", "1",
                 "--nworkers", "1", "--no-dashboard", "--local-directory", str(tmp_path / "w")],
                env=env, stdout=subprocess.DEVNULL, stderr=log))  # fmt: skip
        common = ["sweep", str(spec), "--fmus", str(fmu_dir), "--scheduler", address]

        # Refused: a certificate another CA signed, or a scheduler this client does not trust.
        # Under TLS 1.3 the scheduler refuses a client's certificate after the client's side of
        # the handshake is done, so what the client reads depends on timing: the alert
        # (UNKNOWN_CA), a reset connection or an EOF (all three seen here, on 3.11 to 3.13).
        # The same client with the cluster's own certificate connects below: the certificate
        # is the only difference. The client's own check of the scheduler is deterministic.
        hint = "; check --tls-ca-file, --tls-cert and --tls-key against the cluster's CA"
        for files, causes in (
            ({**stranger, "ca": good["ca"]}, ("UNKNOWN_CA", "Connection reset", "EOF")),
            ({**good, "ca": stranger["ca"]}, ("certificate verify failed",)),
        ):
            capfd.readouterr()
            assert main([*common, "--out", str(tmp_path / "refused"), *_tls_options(files)]) == 1
            err = capfd.readouterr().err
            errors = [line for line in err.splitlines() if "error" in line]
            assert len(errors) == 1 and "Traceback" not in err, err
            head = f"morphsim sweep: error: cannot connect to the Dask scheduler at {address}: "
            assert errors[0].startswith(head) and errors[0].endswith(hint), err
            assert any(cause in errors[0] for cause in causes), err

        assert main([*common, "--out", str(tmp_path / "out"), *_tls_options(good), "--engine",
                     "batch", "--json"]) == 0  # fmt: skip
        out, err = capfd.readouterr()
        summary = json.loads(out)
        assert (summary["ran"], summary["failed"]) == (2, 0) and summary["validation"]["passed"]
        assert not any(noise in err for noise in NOISE), err
        assert "unencrypted" not in err  # tls:// is not warned about
        rows = read_table(tmp_path / "out" / "results.csv")
        assert len(rows) == 2 and all(r["status"] == "ok" for r in rows)
        worker_log = (logs / "worker.log").read_text()
        assert "tls://" in worker_log and not any(n in worker_log for n in NOISE), worker_log
    finally:
        _stop(procs)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--tls-cert", "c.pem"], "--tls-cert applies to an existing cluster: give --scheduler "
                                  "tls://HOST:PORT"),
        (["--scheduler", "tcp://127.0.0.1:8786", "--tls-ca-file", "ca.pem", "--tls-key", "k.pem"],
         "--tls-ca-file and --tls-key apply to a tls:// scheduler, and --scheduler "
         "tcp://127.0.0.1:8786 is tcp://"),
        (["--scheduler", "tls://127.0.0.1:8786"],
         "--scheduler tls://127.0.0.1:8786 is tls:// and needs a CA file, a client certificate "
         "and its key: give --tls-ca-file, --tls-cert and --tls-key, or set "
         "distributed.comm.tls.ca-file, distributed.comm.tls.client.cert and "
         "distributed.comm.tls.client.key in Dask's configuration"),
        (["--scheduler", "tls://127.0.0.1:8786", "--tls-ca-file", "{ca}", "--tls-cert",
          "{missing}", "--tls-key", "{key}"], "--tls-cert {missing}: no such file"),
        (["--scheduler", "tls://127.0.0.1:8786", "--tls-ca-file", "{ca}", "--tls-cert",
          "{cert}", "--tls-key", "{ca}"], "do not load: [SSL]"),
    ],
)  # fmt: skip
def test_tls_options_are_checked_first_with_one_line_naming_them(options, message, tmp_path,
                                                                 capfd):  # fmt: skip
    files = {**_certificates(tmp_path, "t"), "missing": tmp_path / "nowhere.pem"}
    fill = {name: str(path) for name, path in files.items()}
    options = [o.format(**fill) for o in options]
    assert main(["sweep", str(SPEC), *options]) == 1
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("morphsim sweep: error: ") and message.format(**fill) in err, err


def test_tls_files_come_from_dasks_configuration_when_no_option_names_them(tmp_path):
    import dask

    files = _certificates(tmp_path, "c")
    config = {"distributed.comm.tls.ca-file": str(files["ca"]),
              "distributed.comm.tls.client.cert": str(files["cert"]),
              "distributed.comm.tls.client.key": str(files["key"])}  # fmt: skip
    with dask.config.set(config):
        security = cluster_security("tls://127.0.0.1:8786")
        assert security.tls_client_cert == str(files["cert"])
        assert not security.require_encryption  # the configuration's own (unset)
        # An option replaces its own key only, and then encryption is required.
        other = _certificates(tmp_path, "o")
        mixed = cluster_security("tls://127.0.0.1:8786", cert=str(other["cert"]),
                                 key=str(other["key"]))  # fmt: skip
        assert (mixed.tls_ca_file, mixed.tls_client_cert) == (str(files["ca"]), str(other["cert"]))
        assert mixed.require_encryption
    with dask.config.set({**config, "distributed.comm.require-encryption": True}):
        assert cluster_security("tls://127.0.0.1:8786").require_encryption
        assert cluster_security("tcp://127.0.0.1:8786") is None  # plain tcp://: Dask's own
    with dask.config.set({**config, "distributed.comm.tls.ca-file": "/no/ca.pem"}):
        with pytest.raises(
            ValueError,
            match=r"distributed\.comm\.tls\.ca-file \(Dask's "
            r"configuration\) /no/ca.pem: no such file",
        ):
            cluster_security("tls://127.0.0.1:8786")
    # The key inside the certificate file, as Dask allows.
    both = tmp_path / "both.pem"
    both.write_text(files["cert"].read_text() + files["key"].read_text())
    assert cluster_security("tls://h:1", ca_file=str(files["ca"]), cert=str(both)) is not None
    with pytest.raises(ValueError, match="needs its key: give --tls-key"):
        cluster_security("tls://h:1", ca_file=str(files["ca"]), cert=str(files["cert"]))


def test_plain_tcp_beyond_the_loopback_is_warned_about(monkeypatch, capfd):
    for address in (
        "tcp://127.0.0.1:8786",
        "tcp://127.3.4.5:1",
        "tcp://[::1]:8786",
        "localhost:8786",
        "tcp://LOCALHOST:1",
        "tls://10.0.0.5:8786",
        None,
    ):
        assert unencrypted_warning(address) is None, address
    for address in ("tcp://10.0.0.5:8786", "10.0.0.5:8786", "tcp://[fe80::1]:1", "tcp://node7:1"):
        assert "is not on the loopback and tcp:// is unencrypted" in unencrypted_warning(address)

    # On the command line: one line on stderr before the sweep starts (stopped there).
    def stop(*args, **kwargs):
        raise RuntimeError("stopped after the warning")

    monkeypatch.setattr("morphsim.cli.cosim_commands.ensure_fmus", lambda args: None)
    monkeypatch.setattr("morphsim.sweep.runner.run_sweep", stop)
    assert main(["sweep", str(SPEC), "--scheduler", "tcp://10.0.0.5:8786"]) == 1
    lines = capfd.readouterr().err.splitlines()
    assert lines[0].startswith("morphsim sweep: warning: the scheduler tcp://10.0.0.5:8786 is ")
    assert "use a tls:// scheduler" in lines[0] and lines[1].endswith("stopped after the warning")
    assert len(lines) == 2


@pytest.fixture
def slow_heartbeat_replies(monkeypatch):
    """A scheduler that answers a worker's heartbeat 0.95 s late (0.5 s apart, so one is almost
    always in flight), as a loaded machine does now and then: a worker closing meets it."""
    from distributed import Scheduler

    start = Scheduler.__init__

    def init(self, *args, **kwargs):
        start(self, *args, **kwargs)
        reply = self.handlers["heartbeat_worker"]

        async def late(**kwargs):
            await asyncio.sleep(0.95)
            return reply(**kwargs)

        self.handlers["heartbeat_worker"] = late

    monkeypatch.setattr(Scheduler, "__init__", init)


@pytest.mark.parametrize("engine", ["fmu", "batch"])
def test_a_local_cluster_closes_without_a_workers_traceback(engine, fmu_dir, tmp_path, capfd,
                                                            slow_heartbeat_replies):  # fmt: skip
    """Each worker's heartbeat is in flight when the sweep closes its LocalCluster; the workers
    (processes that write to this test's stderr, captured at the file descriptor) print no
    "Failed to communicate with scheduler during heartbeat" traceback. Without
    :class:`~morphsim.sweep.worker.QuietClose` both workers print one, nearly every time."""
    summary = run_sweep(parse_sweep(SHORT), fmu_dir, tmp_path / engine, workers=2, engine=engine,
                        progress=False)  # fmt: skip
    assert summary["ran"] == 2 and summary["failed"] == 0
    err = capfd.readouterr().err
    assert not any(noise in err for noise in NOISE), err
