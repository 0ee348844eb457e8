"""PAdES-signed certificates (pyHanko) with a throwaway self-signed key; unsigned drafts."""
import copy
import datetime as dt
import hashlib
import io
import json
import re
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import yaml
from _shared import production_config, suite_config
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec, rsa
from cryptography.hazmat.primitives.serialization import pkcs12
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from accelcal import simulate
from accelcal.issuance import cert_pdf, cert_render, cert_signing, register
from accelcal.run import issue_job, job_files

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}
PASSPHRASE = "correct horse 17"          # lives only in the test's environment
ENV = "AL15_TEST_SIGNING_PASSPHRASE"


def make_cert(cn, eku=None, ca=True, days=30, rsa_key=True):
    """(private key, certificate) of a throwaway self-signed RSA (or EC P-256) certificate."""
    key = (rsa.generate_private_key(public_exponent=65537, key_size=2048) if rsa_key
           else ec.generate_private_key(ec.SECP256R1()))
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn),
                      x509.NameAttribute(NameOID.ORGANIZATION_NAME, "AL-15 test lab")])
    now = dt.datetime.now(dt.timezone.utc)
    b = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - dt.timedelta(days=1))
         .not_valid_after(now + dt.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
         .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=True,
                                      key_encipherment=False, data_encipherment=False,
                                      key_agreement=False, key_cert_sign=ca, crl_sign=False,
                                      encipher_only=False, decipher_only=False), critical=True))
    if eku:
        b = b.add_extension(x509.ExtendedKeyUsage(eku), critical=True)
    return key, b.sign(key, hashes.SHA256())


def write_p12(path, key, cert, passphrase):
    path.write_bytes(pkcs12.serialize_key_and_certificates(
        b"signer", key, cert, None, serialization.BestAvailableEncryption(passphrase.encode())))
    return path


def load_cfg():
    return suite_config()


def der(cert):
    return cert.public_bytes(serialization.Encoding.DER)


@pytest.fixture(scope="module")
def key(tmp_path_factory):
    d = tmp_path_factory.mktemp("key")
    k, c = make_cert("O. Kovalenko, Head of metrology")
    return {"key": k, "cert": c, "p12": write_p12(d / "signer.p12", k, c, PASSPHRASE),
            "sha": hashlib.sha256(der(c)).hexdigest()}


def signing_cfg(key):
    cfg = load_cfg()
    cfg["signing"] = {"pkcs12": str(key["p12"]), "passphrase_env": ENV}
    return cfg


def run_lot(base, lot, cfg, n=1, seed=7, reuse=True):
    arch = base / "archive"
    if not (arch / lot).exists():
        simulate.write_lot(arch, lot, n_serials=n, seed=seed, stand=FAST_STAND)
    cfg = copy.deepcopy(cfg)
    cfg.setdefault("batch", {})["reuse_unchanged"] = reuse
    out = base / "results" / lot
    serials = [s["serial"] for s in yaml.safe_load((arch / lot / "lot.yaml").read_text())
               ["serials"]]
    issue_job.run_chunk(arch / lot, out, serials, cfg, base / f"{lot}.status.json")
    return out, serials


@pytest.fixture(scope="module")
def signed(tmp_path_factory, key):
    mp = pytest.MonkeyPatch()
    mp.setenv(ENV, PASSPHRASE)
    base = tmp_path_factory.mktemp("signed")
    cfg = signing_cfg(key)
    out, serials = run_lot(base, "LS-1", cfg)
    s = serials[0]
    yield {"cfg": cfg, "base": base, "out": out, "serial": s,
           "pdf": (out / s / "certificate.pdf").read_bytes(),
           "res_bytes": (out / s / "results.json").read_bytes()}
    mp.undo()


@pytest.fixture(scope="module")
def unsigned(tmp_path_factory):
    base = tmp_path_factory.mktemp("unsigned")
    out, serials = run_lot(base, "LU-1", load_cfg())
    s = serials[0]
    return {"out": out, "serial": s, "pdf": (out / s / "certificate.pdf").read_bytes(),
            "res": json.loads((out / s / "results.json").read_bytes())}


def xmp_producer(pdf):
    m = re.search(r'pdf:Producer(?:="|>)([^"<]*)', cert_pdf.pdf_xmp(pdf))
    return m.group(1) if m else None


# --- signed -------------------------------------------------------------------------------

def test_signed_certificate_validates_against_the_signer_certificate(signed, key):
    sigs = cert_signing.validate_signatures(signed["pdf"], trust_der=[der(key["cert"])])
    assert len(sigs) == 1
    s = sigs[0]
    assert s["intact"] and s["valid"] and s["trusted"] and s["coverage"] == "ENTIRE_FILE"
    assert s["signer"]["certificate_sha256"] == key["sha"]


def test_signature_from_another_key_is_not_trusted_against_ours(signed, key):
    other_key, other = make_cert("Somebody else")
    sigs = cert_signing.validate_signatures(signed["pdf"], trust_der=[der(other)])
    assert not sigs[0]["trusted"] and not sigs[0]["ok"]


def test_results_json_records_the_signer(signed, key):
    res = json.loads(signed["res_bytes"])
    sig = res["signature"]
    assert sig["status"] == "signed" and sig["level"] == "PAdES B-B"
    assert sig["certificate_sha256"] == key["sha"]
    assert "O. Kovalenko" in sig["signer"]


def test_signed_pdf_stays_pdfa3b_with_its_attachment(signed):
    pdf = signed["pdf"]
    assert cert_pdf.pdfa_identification(pdf) == ("3", "B")
    assert pdf.startswith(b"%PDF-1.7") and cert_pdf.pdf_version(pdf) == "1.7"
    info = cert_pdf.pdf_info(pdf)
    assert info["/Producer"] == xmp_producer(pdf)          # PDF/A: Info == XMP
    assert "pyHanko" in info["/Producer"]
    assert cert_pdf._dates_agree(pdf)                   # ModDate == xmp:ModifyDate
    att = cert_pdf.pdf_attachments(pdf)
    assert att["results.json"] == (signed["res_bytes"], "Data")
    assert cert_pdf.pdf_catalog_af(pdf) == ["results.json", "certificate.dcc.xml"]
    # the DCC is inside the signed revision (embedded before signing): the signature
    # covering the entire file covers it; it names the key's holder
    from lxml import etree

    xml = (signed["out"] / signed["serial"] / "certificate.dcc.xml").read_bytes()
    assert att["certificate.dcc.xml"] == (xml, "Alternative")
    (v,) = cert_signing.validate_signatures(pdf)
    assert v["intact"] and v["coverage"] == "ENTIRE_FILE"
    holder = etree.fromstring(xml).find(".//{https://ptb.de/dcc}respPerson[@id="
                                        "'accelcal_signingKey']")
    signer = json.loads(signed["res_bytes"])["signature"]["signer"]
    assert "Kovalenko" in signer and "".join(holder.find(
        "{https://ptb.de/dcc}person").itertext()).strip() == signer
    xmp = cert_pdf.pdf_xmp(pdf)
    assert json.loads(signed["res_bytes"])["certificate_id"] in xmp


def test_signed_signature_box_names_the_signer(signed):
    last = re.sub(r"\s+", " ", cert_pdf.pdf_page_texts(signed["pdf"])[-1])
    assert "Digitally signed, PAdES B-B" in last and "O. Kovalenko" in last
    assert "UNSIGNED DRAFT" not in last


def test_register_stores_the_signed_file_and_verify_checks_the_signature(signed, key):
    with register.open_register(signed["cfg"], signed["out"]) as reg:
        entry = reg.current("LS-1", signed["serial"])
        assert entry["pdf_sha256"] == hashlib.sha256(signed["pdf"]).hexdigest()
        v = reg.verify_pdf(signed["out"] / signed["serial"] / "certificate.pdf")
    assert v["ok"], v["checks"]
    sig = next(c for c in v["checks"] if c["check"] == "signature")
    assert sig["ok"] and "PAdES B-B" in sig["detail"]
    assert next(c for c in v["checks"] if c["check"] == "revision")["ok"]
    cli = subprocess.run([sys.executable, str(ROOT / "scripts" / "register_cli.py"),
                          "--register",
                          str(signed["base"] / "results" / ".accelcal" / "register.sqlite"),
                          "verify", str(signed["out"] / signed["serial"] / "certificate.pdf")],
                         capture_output=True, text=True)
    assert cli.returncode == 0, cli.stdout + cli.stderr
    assert "[ok] signature" in cli.stdout and PASSPHRASE not in cli.stdout + cli.stderr


def test_tampered_signed_file_fails_the_signature_check(signed):
    pdf = bytearray(signed["pdf"])
    # a byte inside the signed first revision (the page content), not the /Contents hole
    i = pdf.index(b"/Title")
    pdf[i + 8] ^= 0x01
    name, ok, detail = register._signature_check(bytes(pdf), json.loads(signed["res_bytes"]))
    assert not ok


def test_file_signed_by_another_key_fails_the_signature_check(signed, key, tmp_path,
                                                             monkeypatch):
    k2, c2 = make_cert("Impostor")
    p = write_p12(tmp_path / "other.p12", k2, c2, "x")
    monkeypatch.setenv("OTHER_PASS", "x")
    cfg = {**signed["cfg"], "signing": {"pkcs12": str(p), "passphrase_env": "OTHER_PASS"}}
    # strip back to the unsigned revision: the bytes before the signature's update
    first = signed["pdf"][: signed["pdf"].index(b"%%EOF") + 6]
    other = cert_signing.sign_pdf(first, cfg)
    assert cert_signing.validate_signatures(other)[0]["ok"]      # a good signature ...
    name, ok, detail = register._signature_check(other, json.loads(signed["res_bytes"]))
    assert not ok and "not the recorded signer certificate" in detail   # ... by someone else


def test_unchanged_rerun_keeps_the_registered_signed_file(signed, monkeypatch):
    """Re-signing gives other bytes (signing time); the issued file stays, still valid."""
    monkeypatch.setenv(ENV, PASSPHRASE)
    before = (signed["out"] / signed["serial"] / "certificate.pdf").read_bytes()
    run_lot(signed["base"], "LS-1", signed["cfg"], reuse=False)       # processed again
    after = (signed["out"] / signed["serial"] / "certificate.pdf").read_bytes()
    assert after == before
    with register.open_register(signed["cfg"], signed["out"]) as reg:
        assert reg.verify_pdf(signed["out"] / signed["serial"] / "certificate.pdf")["ok"]
        assert len(reg.entries(lot="LS-1")) == 1


@pytest.fixture()
def tsa_url():
    """A loopback RFC 3161 timestamp server (pyHanko's local test TSA behind HTTP)."""
    import http.server
    import threading

    from asn1crypto import keys as akeys
    from asn1crypto import tsp
    from asn1crypto import x509 as ax509
    from pyhanko.sign.timestamps import DummyTimeStamper

    tk, tc = make_cert("Test TSA", eku=[ExtendedKeyUsageOID.TIME_STAMPING], ca=True)
    tsa = DummyTimeStamper(tsa_cert=ax509.Certificate.load(der(tc)),
                           tsa_key=akeys.PrivateKeyInfo.load(tk.private_bytes(
                               serialization.Encoding.DER, serialization.PrivateFormat.PKCS8,
                               serialization.NoEncryption())))
    seen = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self):
            req = tsp.TimeStampReq.load(self.rfile.read(int(self.headers["Content-Length"])))
            seen.append(self.headers.get("Content-Type"))
            body = tsa.request_tsa_response(req).dump()
            self.send_response(200)
            self.send_header("Content-Type", "application/timestamp-reply")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *a):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    yield {"url": f"http://127.0.0.1:{srv.server_address[1]}/tsa", "cert": tc, "seen": seen}
    srv.shutdown()
    srv.server_close()


def test_pades_b_t_with_the_configured_timestamp_server(signed, key, tsa_url, tmp_path,
                                                       monkeypatch):
    monkeypatch.setenv(ENV, PASSPHRASE)
    cfg = {**signed["cfg"], "signing": {**signed["cfg"]["signing"],
                                        "timestamp_url": tsa_url["url"]}}
    out, serials = run_lot(tmp_path, "LT-1", cfg)
    pdf = (out / serials[0] / "certificate.pdf").read_bytes()
    # pyHanko asks once to size the signature, once for the token
    assert tsa_url["seen"] and set(tsa_url["seen"]) == {"application/timestamp-query"}
    assert json.loads((out / serials[0] / "results.json").read_bytes())["signature"][
        "level"] == "PAdES B-T"
    s = cert_signing.validate_signatures(pdf, trust_der=[der(key["cert"]),
                                                        der(tsa_url["cert"])])[0]
    assert s["ok"] and s["timestamp"]
    assert cert_pdf.pdf_info(pdf)["/Producer"] == xmp_producer(pdf)
    with register.open_register(cfg, out) as reg:
        v = reg.verify_pdf(out / serials[0] / "certificate.pdf")
    assert v["ok"] and "timestamped" in next(c for c in v["checks"]
                                             if c["check"] == "signature")["detail"]


# --- passphrase and configuration ---------------------------------------------------------

def test_passphrase_only_from_the_environment(key, monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    cert_pdf._SIGNER.clear()
    cfg = signing_cfg(key)
    with pytest.raises(cert_signing.SigningError, match=ENV):
        cert_signing.signature_record(cfg)
    monkeypatch.setenv(ENV, "Xq9-" + PASSPHRASE)
    with pytest.raises(cert_signing.SigningError) as e:
        cert_signing.signature_record(cfg)
    assert "Xq9-" not in str(e.value) and PASSPHRASE not in str(e.value)
    schema = yaml.safe_load((ROOT / "workflow" / "schemas" / "config.schema.yaml").read_text())
    bad = {**load_cfg(), "signing": {"pkcs12": "k.p12", "passphrase": PASSPHRASE}}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)
    jsonschema.validate(signing_cfg(key), schema)
    jsonschema.validate(production_config(), schema)    # shipped config: signing all null


def test_ec_key_is_refused_it_would_make_the_pdf_version_2(tmp_path, monkeypatch):
    """Control of the choice: pyHanko marks an ECDSA P-256 signature as PDF 2.0."""
    k, c = make_cert("EC signer", rsa_key=False)
    p = write_p12(tmp_path / "ec.p12", k, c, "x")
    monkeypatch.setenv("EC_PASS", "x")
    cfg = {**load_cfg(), "signing": {"pkcs12": str(p), "passphrase_env": "EC_PASS"}}
    with pytest.raises(cert_signing.SigningError, match="RSA"):
        cert_signing.signature_record(cfg)
    # what would happen: the signed file declares PDF 2.0
    from pyhanko.pdf_utils.incremental_writer import IncrementalPdfFileWriter
    from pyhanko.sign import fields, signers

    first = cert_render.html_to_pdf("<html><body><p>x</p></body></html>", date="2026-12-01")
    signer = signers.SimpleSigner.load_pkcs12_data(p.read_bytes(), [], passphrase=b"x")
    out = signers.sign_pdf(IncrementalPdfFileWriter(io.BytesIO(first)),
                           signers.PdfSignatureMetadata(
                               field_name="S", subfilter=fields.SigSeedSubFilter.PADES),
                           signer=signer).getvalue()
    assert cert_pdf.pdf_version(first) == "1.7" and cert_pdf.pdf_version(out) == "2.0"


def test_unusable_key_fails_the_job_not_one_serial(key, tmp_path, monkeypatch, capfd):
    """A software/environment fault: the job fails (issue 12), the serial is not rejected."""
    monkeypatch.delenv(ENV, raising=False)
    cert_pdf._SIGNER.clear()
    with pytest.raises(job_files.SoftwareFault):
        run_lot(tmp_path, "LK-1", signing_cfg(key))
    assert not list((tmp_path / "results").rglob("certificate.pdf"))
    err = capfd.readouterr().err
    assert "SigningError" in err and f"passphrase variable {ENV} is not set" in err
    assert PASSPHRASE not in err


# --- unsigned -----------------------------------------------------------------------------

def test_without_key_the_certificate_is_an_unsigned_draft(unsigned):
    assert unsigned["res"]["signature"]["status"] == "unsigned draft"
    assert cert_signing.validate_signatures(unsigned["pdf"]) == []
    last = re.sub(r"\s+", " ", cert_pdf.pdf_page_texts(unsigned["pdf"])[-1])
    assert "UNSIGNED DRAFT" in last
    info = cert_pdf.pdf_info(unsigned["pdf"])
    assert info["/Producer"] == xmp_producer(unsigned["pdf"])
    with register.open_register(load_cfg(), unsigned["out"]) as reg:
        v = reg.verify_pdf(unsigned["out"] / unsigned["serial"] / "certificate.pdf")
    sig = next(c for c in v["checks"] if c["check"] == "signature")
    assert v["ok"] and "unsigned draft" in sig["detail"]
