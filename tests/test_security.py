"""TLS, user/password authentication, mTLS and access control on loopback, run from the example configs.

config/zenoh-router-secure.json5 (the router) and config/zenoh-tls-auth.json5 (posedot's client)
are loaded as they are; only certificate paths, the users file and the port are replaced.
"""

import json
import shutil
import subprocess
from pathlib import Path

import msgpack
import pytest
import zenoh
from test_service import _check_against_batch, _poses

from posedot_service import Service, load_settings

from zenoh_helpers import Collector, free_port, get, wait_for

ROOT = Path(__file__).resolve().parent.parent
MP = zenoh.Encoding("application/msgpack")
USERS = {"posedot": "posedot-pw", "bridge": "bridge-pw", "consumer": "consumer-pw"}
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="the certificates are made with openssl")


def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _ca(d: Path, name: str):
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-keyout", f"{name}-key.pem",
             "-out", f"{name}.pem", "-days", "2", "-subj", f"/CN={name}", cwd=d)


def _signed(d: Path, name: str, ca: str, cn: str):
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-keyout", f"{name}-key.pem",
             "-out", f"{name}.csr", "-subj", f"/CN={cn}", cwd=d)
    (d / f"{name}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}-key.pem", "-CAcreateserial",
             "-out", f"{name}-cert.pem", "-days", "2", "-extfile", f"{name}.ext", cwd=d)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    _ca(d, "ca")
    _ca(d, "other-ca")
    _signed(d, "router", "ca", "localhost")
    _signed(d, "posedot", "ca", "posedot")
    (d / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    return d


def _set(conf: zenoh.Config, **values) -> zenoh.Config:
    for key, value in values.items():
        conf.insert_json5(key.replace("__", "/"), json.dumps(value))
    return conf


def open_router(pki: Path, mtls: bool = False):
    port = free_port()
    conf = zenoh.Config.from_file(str(ROOT / "config" / "zenoh-router-secure.json5"))
    _set(conf, listen__endpoints=[f"tls/127.0.0.1:{port}"],
         transport__link__tls__listen_private_key=str(pki / "router-key.pem"),
         transport__link__tls__listen_certificate=str(pki / "router-cert.pem"),
         transport__auth__usrpwd__dictionary_file=str(pki / "users.txt"))
    if mtls:
        _set(conf, transport__link__tls__enable_mtls=True, transport__link__tls__root_ca_certificate=str(pki / "ca.pem"))
    return zenoh.open(conf), port


def client_config(pki: Path, port: int, user="posedot", password=None, ca="ca", proto="tls", cert=None) -> zenoh.Config:
    """posedot's example client file, pointed at the test's router, as a given user."""
    conf = zenoh.Config.from_file(str(ROOT / "config" / "zenoh-tls-auth.json5"))
    _set(conf, connect__endpoints=[f"{proto}/127.0.0.1:{port}"], connect__timeout_ms=3000,
         transport__link__tls__root_ca_certificate=str(pki / f"{ca}.pem"))
    if user is None:
        conf.insert_json5("transport/auth/usrpwd", "{}")
    else:
        _set(conf, transport__auth__usrpwd__user=user, transport__auth__usrpwd__password=password or USERS[user])
    if cert:  # mTLS: the client, too, says enable_mtls, or it sends no certificate
        _set(conf, transport__link__tls__enable_mtls=True, transport__link__tls__connect_private_key=str(pki / f"{cert}-key.pem"),
             transport__link__tls__connect_certificate=str(pki / f"{cert}-cert.pem"))
    return conf


def _service(pki, port, **kw):
    session = zenoh.open(client_config(pki, port, **kw))
    settings = load_settings(env={"POSEDOT_INSTANCE": f"secure{port}", "POSEDOT_ESTIMATOR__MODES": '["causal"]'})
    service = Service(settings, session, stamped_by_zenoh=True)
    service.start()
    return service, session


def test_the_right_clients_get_estimates_and_the_acl_holds(pki):
    router, port = open_router(pki)
    service, srv = _service(pki, port)
    bridge = zenoh.open(client_config(pki, port, user="bridge"))
    consumer = zenoh.open(client_config(pki, port, user="consumer"))
    try:
        everything = Collector(consumer, "posedot/**")
        wait_for(lambda: get(consumer, "posedot/@status")[0], what="the service through the router")
        t, p, q = _poses(n=100)
        for i in range(100):
            bridge.put("mocap/legit/pose", msgpack.packb({"t": float(t[i]), "p": p[i].tolist(), "q": q[i].tolist()}), encoding=MP)
        # denied by the ACL: the consumer may not put poses, the bridge may not put estimates
        consumer.put("mocap/rogue/pose", msgpack.packb({"t": 1.0, "p": [0, 0, 0], "q": [1, 0, 0, 0]}), encoding=MP)
        bridge.put("posedot/forged/state", msgpack.packb({"body": "forged"}), encoding=MP)
        wait_for(lambda: len(everything.messages("legit")) == 100, what="the legitimate estimates")
        _check_against_batch(everything.messages("legit"), t, p, q, 0.1, "causal")
        # the denied puts were sent before the last legitimate pose, on the same links: they would have arrived
        (_, status), = get(consumer, "posedot/@status")[0]
        assert set(status["bodies"]) == {"legit"}
        assert {k for k, _, _, _ in everything.items} == {"posedot/legit/state"}
    finally:
        service.stop()
        for s in (consumer, bridge, srv, router):
            s.close()


@pytest.mark.parametrize(
    "kw",
    [{"password": "wrong"}, {"user": None}, {"ca": "other-ca"}, {"proto": "tcp"}],
    ids=["wrong password", "no credentials", "wrong CA", "plain tcp on the TLS port"],
)
def test_wrong_clients_are_refused(pki, kw):
    router, port = open_router(pki)
    try:
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(client_config(pki, port, **kw))
        zenoh.open(client_config(pki, port)).close()  # and the right one, to the same router, is not
    finally:
        router.close()


def test_mtls_needs_a_certificate_of_the_ca(pki):
    router, port = open_router(pki, mtls=True)
    try:
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(client_config(pki, port))
        service, srv = _service(pki, port, cert="posedot")
        try:
            wait_for(lambda: service.status()["health"] == "ok", what="the service up over mTLS")
        finally:
            service.stop()
            srv.close()
    finally:
        router.close()
