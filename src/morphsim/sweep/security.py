"""How a sweep reaches an existing Dask cluster: TLS for a ``tls://`` scheduler, a warning for
plain ``tcp://`` beyond this machine, and one line when the scheduler refuses the client.

A ``tls://`` scheduler (``dask scheduler --tls-ca-file CA --tls-cert CERT --tls-key KEY``)
accepts only clients whose certificate its CA signed, and the client checks the scheduler's
against the same CA (mutual TLS). The client's three files come from ``--tls-ca-file``,
``--tls-cert`` and ``--tls-key`` (Dask's own option names) or, for each one not given, from
Dask's configuration (``distributed.comm.tls.ca-file``, ``distributed.comm.tls.client.cert``,
``distributed.comm.tls.client.key``; :class:`distributed.security.Security` reads them). The key
may be left out when the certificate file holds it too, as Dask allows. docs/sweeps.md shows how
to make the certificates and start such a cluster.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path

from morphsim.errors import InputError

__all__ = ["TLS_FILES", "cluster_security", "connection_failure", "unencrypted_warning"]

#: The client's TLS files: Security's field, the command-line option, Dask's configuration key.
TLS_FILES = (
    ("tls_ca_file", "--tls-ca-file", "distributed.comm.tls.ca-file"),
    ("tls_client_cert", "--tls-cert", "distributed.comm.tls.client.cert"),
    ("tls_client_key", "--tls-key", "distributed.comm.tls.client.key"),
)
_WHAT = {"tls_ca_file": "a CA file", "tls_client_cert": "a client certificate",
         "tls_client_key": "its key"}  # fmt: skip


def _scheme(address: str) -> str:
    from distributed.comm import parse_address

    return parse_address(address)[0]


def _inline(value: str) -> bool:
    """Whether a Security field holds PEM text rather than a path (Dask accepts both)."""
    return "-----BEGIN" in value


def cluster_security(
    scheduler: str | None,
    ca_file: str | None = None,
    cert: str | None = None,
    key: str | None = None,
):
    """The :class:`distributed.security.Security` a client of ``scheduler`` connects with.

    Parameters
    ----------
    scheduler
        The scheduler's address (``tls://HOST:PORT``, ``tcp://HOST:PORT``), or None for a
        local cluster.
    ca_file, cert, key
        ``--tls-ca-file``, ``--tls-cert``, ``--tls-key``: the CA that signed the cluster's
        certificates, this client's certificate and its key (PEM files); each one not given
        comes from Dask's configuration.

    Returns
    -------
    distributed.security.Security or None
        For a ``tls://`` scheduler, the files above, with encryption required if an option is
        given (else as ``distributed.comm.require-encryption`` says); None otherwise (the
        client then uses Dask's configuration as it is).

    Raises
    ------
    InputError
        TLS options without a ``tls://`` scheduler, a file that does not exist (named with its
        option or configuration key), a ``tls://`` scheduler without a CA file, certificate or
        key (the message names the options and configuration keys that would give them), or
        files that do not load (not PEM, a key that is not the certificate's).
    """
    given = {field: value for (field, _, _), value in zip(TLS_FILES, (ca_file, cert, key),
                                                         strict=True) if value}  # fmt: skip
    flags = _listed([flag for field, flag, _ in TLS_FILES if field in given])
    apply = "applies" if len(given) == 1 else "apply"
    if not scheduler:
        if given:
            raise InputError(
                f"{flags} {apply} to an existing cluster: give --scheduler tls://HOST:PORT "
                "(the local cluster runs on this machine and needs no TLS)"
            )
        return None
    if _scheme(scheduler) != "tls":
        if given:
            raise InputError(
                f"{flags} {apply} to a tls:// scheduler, and --scheduler {scheduler} is "
                f"{_scheme(scheduler)}://: give the scheduler's tls:// address"
            )
        return None
    from distributed.security import Security

    # Options given: encryption required whatever the configuration says; none given: the
    # configuration alone, as Dask's own Client would read it.
    security = Security(require_encryption=True, **given) if given else Security()
    values = {field: getattr(security, field) for field, _, _ in TLS_FILES}
    for field, flag, name in TLS_FILES:
        value = values[field]
        if value and not _inline(value) and not Path(value).is_file():
            where = flag if field in given else f"{name} (Dask's configuration)"
            raise InputError(f"{where} {value}: no such file")
    holds_key = values["tls_client_cert"] and _holds_key(values["tls_client_cert"])
    missing = [(field, flag, name) for field, flag, name in TLS_FILES if not values[field]
               and not (field == "tls_client_key" and holds_key)]  # fmt: skip
    if missing:
        raise InputError(
            f"--scheduler {scheduler} is tls:// and needs "
            f"{_listed([_WHAT[field] for field, _, _ in missing])}: give "
            f"{_listed([flag for _, flag, _ in missing])}, or set "
            f"{_listed([name for _, _, name in missing])} in Dask's configuration "
            "(docs/sweeps.md)"
        )
    try:
        security.get_connection_args("client")  # loads the files: a bad one fails here
    except (OSError, ValueError) as exc:  # ssl.SSLError is an OSError
        files = ", ".join(f"{values[field]}" for field, _, _ in TLS_FILES if values[field])
        raise InputError(f"the TLS files {files} do not load: {exc}") from None
    return security


def _listed(items: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return " and ".join([", ".join(items[:-1]), items[-1]] if len(items) > 1 else items)


def _holds_key(cert: str) -> bool:
    """Whether a certificate (a path or PEM text) carries its private key too."""
    if _inline(cert):
        return "PRIVATE KEY-----" in cert
    try:
        return "PRIVATE KEY-----" in Path(cert).read_text(errors="replace")
    except OSError:
        return False  # reported as a missing file


def _loopback(host: str) -> bool:
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: where it resolves to is not ours to guess
        return False


def unencrypted_warning(scheduler: str | None) -> str | None:
    """A one-line warning for a plain ``tcp://`` scheduler that is not on the loopback
    (127.0.0.0/8, ::1, localhost), or None: the FMUs, parameters and results would cross the
    network unencrypted."""
    if not scheduler:
        return None
    from distributed.comm import get_address_host

    try:
        scheme, host = _scheme(scheduler), get_address_host(scheduler)
    except ValueError:  # not a host:port address; the client names what is wrong with it
        return None
    if scheme != "tcp" or _loopback(host):
        return None
    return (
        f"the scheduler {scheduler} is not on the loopback and tcp:// is unencrypted: the FMUs, "
        "parameters and results cross the network in clear; use a tls:// scheduler "
        "(--tls-ca-file, --tls-cert, --tls-key; docs/sweeps.md)"
    )


def connection_failure(scheduler: str, exc: BaseException) -> str:
    """One line for a client that could not connect to ``scheduler``: the scheduler, the
    cause (the TLS error when the handshake failed), and for ``tls://`` what to check."""
    try:
        scheme = _scheme(scheduler)
    except ValueError:
        scheme = ""
    causes, seen = [], exc
    while seen is not None and len(causes) < 4:  # Dask's own message, then what it wraps
        text = " ".join(str(seen).split())
        if text.startswith("in <") and ">: " in text:  # "in <TLS (closed) local=...>: ..."
            text = text.split(">: ", 1)[1]
        if text and not any(text in earlier for earlier in causes):  # Dask repeats its cause
            causes.append(text)
        seen = seen.__cause__
    cause = "; ".join(causes) or type(exc).__name__
    message = f"cannot connect to the Dask scheduler at {scheduler}: {cause}"
    if scheme == "tls":  # each side accepts only a certificate the CA it knows signed
        message += "; check --tls-ca-file, --tls-cert and --tls-key against the cluster's CA"
    return message
