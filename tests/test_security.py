"""Security: safe YAML, inert data text, a URL fetcher that fetches nothing foreign, no shell.

The "not fetched" proofs do not trust the fetcher's own bookkeeping: a Python
audit hook records every file the process opens, and a local HTTP server
records every request it receives.  Positive controls show both detectors
work.
"""
import ast
import http.server
import json
import re
import sys
import threading
import urllib.request
from pathlib import Path

import pytest
from _shared import suite_config

from accelcal import simulate
from accelcal.archive import layout, lot_reader, safe_text, yaml_reader
from accelcal.issuance import cert_pdf, cert_render
from accelcal.run import fingerprint, issue_job

ROOT = Path(__file__).resolve().parents[1]
FAST_STAND = {"launches_s": [300, 300, 900], "ramp": False}

# --- detectors ------------------------------------------------------------------------------

_OPENED = []
_RECORDING = [False]


def _audit(event, args):
    if _RECORDING[0] and event == "open" and args and isinstance(args[0], (str, bytes, Path)):
        _OPENED.append(str(Path(args[0] if not isinstance(args[0], bytes)
                                else args[0].decode(errors="replace")).resolve()))


sys.addaudithook(_audit)


class recording_opens:
    """Context manager: list of resolved paths opened by Python code inside it."""

    def __enter__(self):
        _OPENED.clear()
        _RECORDING[0] = True
        return _OPENED

    def __exit__(self, *exc):
        _RECORDING[0] = False


@pytest.fixture()
def http_server():
    hits = []

    class H(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802
            hits.append(self.path)
            self.send_response(200)
            self.send_header("Content-Type", "text/css")
            self.end_headers()
            self.wfile.write(b'p::after { content: "FETCHED-FROM-NETWORK"; }')

        def log_message(self, *a):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), H)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}", hits
    srv.shutdown()


# --- YAML -----------------------------------------------------------------------------------

def write_lot_yaml(tmp_path, text):
    d = tmp_path / "L"
    d.mkdir(exist_ok=True)
    (d / "lot.yaml").write_text(text)
    return d


def good_yaml():
    return simulate.lot_yaml_text("LSEC-1", [("AL15-00001", 1000.0)], simulate.DEFAULT_STAND)


@pytest.mark.parametrize("tag", [
    "!!python/object/apply:os.system ['touch {marker}']",
    "!!python/object/new:subprocess.Popen [['touch', '{marker}']]",
    "!!python/name:os.system",
    "!!python/object:builtins.dict {{}}",
])
def test_python_tags_are_refused_with_a_clear_error(tmp_path, tag):
    marker = tmp_path / "pwned"
    text = good_yaml().replace("product: AL-15", "product: " + tag.format(marker=marker))
    d = write_lot_yaml(tmp_path, text)
    with pytest.raises(yaml_reader.LotError) as e:
        lot_reader.load_lot(d)
    (r,) = e.value.reasons
    assert r["file"] == "lot.yaml" and r["line"] == 3
    assert "tag" in r["message"] and "not allowed" in r["message"]
    assert "python/" in r["message"]
    assert not marker.exists()


def test_yaml_aliases_refused_no_billion_laughs(tmp_path):
    bomb = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
        for p, c in zip("abcdefgh", "bcdefghi"))
    d = write_lot_yaml(tmp_path, good_yaml() + bomb)
    with pytest.raises(yaml_reader.LotError) as e:
        lot_reader.load_lot(d)
    assert "aliases" in e.value.reasons[0]["message"]


def test_duplicate_keys_refused_with_line(tmp_path):
    text = good_yaml() + "serials:\n  - {serial: AL15-00002, sense_resistor_ohm: 1000}\n"
    d = write_lot_yaml(tmp_path, text)
    with pytest.raises(yaml_reader.LotError) as e:
        lot_reader.load_lot(d)
    (r,) = e.value.reasons
    first = next(i for i, s in enumerate(text.split("\n"), 1) if s.startswith("serials:"))
    assert "duplicate key 'serials'" in r["message"] and f"first on line {first}" in r["message"]
    assert r["line"] == len(text.split("\n")) - 2


def test_only_safe_yaml_loading_in_the_code():
    """No yaml.load with an unsafe Loader, no unsafe/full load anywhere in the product."""
    bad = re.compile(r"yaml\.(unsafe_load|full_load|load_all)\b|Loader\s*=\s*yaml\.(Full|Unsafe)?"
                     r"Loader\b|yaml\.load\((?![^)]*Loader=StrictSafeLoader)")
    for p in product_files():
        for m in bad.finditer(p.read_text()):
            pytest.fail(f"{p.relative_to(ROOT)}: unsafe YAML loading {m.group(0)!r}")


@pytest.mark.parametrize("name", ["../AL15-1", "a/b", "AL15-1\n", "", ".hidden", "-x",
                                  "a b", "AL15\u00e4", "x;rm -rf", "$(id)", "C:\\x"])
def test_serial_names_outside_the_rule_are_rejected(name):
    assert not layout.SERIAL_RE.match(name)


@pytest.mark.parametrize("name", ["AL15-00123", "a", "9.x_y-z", "A..B", "A" * 64])
def test_serial_names_inside_the_rule_are_accepted(name):
    assert layout.SERIAL_RE.match(name)
    assert layout.serial_name_problem(name) is None


@pytest.mark.parametrize("name, why", [
    ("A" * 65, "serial name of 65 characters"), ("A" * 300, "serial name of 300 characters"),
    ("rejected.json", "is the name of an output file"), ("Lot-Summary.CSV", "output file"),
    ("register.sqlite", "output file"), ("certificate.pdf", "output file"),
    ("AL15-1\u202e", "is not allowed"), ("AL15-\ud800", "is not allowed"), (83, "is not text")])
def test_serial_names_that_cannot_be_paths_are_refused_with_the_cause(name, why):
    msg = layout.serial_name_problem(name)
    assert msg is not None and why in msg
    assert safe_text.show(msg, 10**4) == msg   # the message itself carries no unsafe character


# --- rendering: data text is inert, nothing foreign is fetched --------------------------------

OPERATOR = "<b>Bold</b> {{ 7*7 }} <script>alert(1)</script>"
CUSTOMER = '<img src="file:///etc/passwd"> & {% if true %}yes{% endif %}'


@pytest.fixture(scope="module")
def injected(tmp_path_factory):
    """One serial through the real chunk runner with markup in operator and customer."""
    import pytest as _pytest

    base = tmp_path_factory.mktemp("sec")
    arch = base / "archive"
    truths = simulate.write_lot(arch, "LSEC-1", n_serials=1, seed=9, stand=FAST_STAND)
    p = arch / "LSEC-1" / "lot.yaml"
    txt = p.read_text().replace("operator: I. Petrenko",
                                f"operator: {json.dumps(OPERATOR)}\n"
                                f"customer: {json.dumps(CUSTOMER)}")
    p.write_text(txt)
    cfg = suite_config()
    # the DCC takes the named customer's contact from the configuration
    cfg["dcc"]["customers"] = {CUSTOMER: {"email": "<a>&@x.example.org", "city": "C",
                                          "country_code": "UA"}}
    html = []
    orig = cert_render.render_certificate

    def capture(ctx):
        html.append(orig(ctx))
        return html[-1]

    mp = _pytest.MonkeyPatch()
    mp.setattr(cert_render, "render_certificate", capture)
    out = base / "results" / "LSEC-1"
    status = base / "status.json"
    # the templates' hash is computed once per process: forget it, so this run reads the
    # templates (the detector's control below) whatever ran before in this process
    fingerprint.templates_sha256.cache_clear()
    try:
        with recording_opens() as opened:
            issue_job.run_chunk(arch / "LSEC-1", out, list(truths), cfg, status)
            issue_job.lot_summary(arch / "LSEC-1", out, [status], cfg)
            opened = list(opened)
    finally:
        mp.undo()
    s = next(iter(truths))
    return {"html": html, "out": out, "serial": s, "opened": opened, "status": status}


def test_data_text_is_escaped_in_the_certificate_html(injected):
    assert json.loads(injected["status"].read_text())["serials"][0]["status"] == "accepted"
    (html,) = injected["html"]
    assert "&lt;b&gt;Bold&lt;/b&gt; {{ 7*7 }} &lt;script&gt;" in html
    assert "&lt;img src=&#34;file:///etc/passwd&#34;&gt; &amp; {% if true %}yes{% endif %}" \
        in html
    assert "<b>Bold</b>" not in html and "<script>" not in html and "<img src=\"file" not in html
    assert "Bold&lt;/b&gt; 49" not in html and ">yes<" not in html


def test_data_text_appears_literally_in_the_pdf(injected):
    pdf = injected["out"] / injected["serial"] / "certificate.pdf"
    text = re.sub(r"\s+", " ", " ".join(cert_pdf.pdf_page_texts(pdf.read_bytes())))
    assert "<b>Bold</b> {{ 7*7 }}" in text
    assert '<img src="file:///etc/passwd">' in text


def test_data_text_is_text_in_the_dcc(injected):
    from lxml import etree

    xml = (injected["out"] / injected["serial"] / "certificate.dcc.xml").read_bytes()
    root = etree.fromstring(xml)                   # well-formed despite the markup
    texts = {e.text for e in root.iter()}
    assert OPERATOR in texts and CUSTOMER in texts and "<a>&@x.example.org" in texts
    assert not any(etree.QName(e).localname in ("b", "script", "img") for e in root.iter())
    assert b"&lt;script&gt;" in xml and b"<script>" not in xml


def test_data_text_is_escaped_in_the_lot_summary(injected):
    html = (injected["out"] / "lot-summary.html").read_text()
    assert "&lt;b&gt;Bold&lt;/b&gt; {{ 7*7 }}" in html and "<b>Bold</b>" not in html


def test_processing_never_opened_the_file_named_in_data(injected):
    opened = injected["opened"]
    assert opened, "the audit hook saw nothing: detector broken"
    assert "/etc/passwd" not in opened
    # control: the detector does see the archive files and the templates being read
    assert any("/archive/LSEC-1/" in p for p in opened)
    assert any(p.startswith(str(cert_render.TEMPLATES.resolve())) for p in opened)


def test_every_template_is_autoescaped():
    env = cert_render.env()
    for t in sorted(cert_render.TEMPLATES.glob("*.j2")):
        ae = env.autoescape(t.name) if callable(env.autoescape) else env.autoescape
        assert ae is True, t.name
    assert env.from_string("{{ x }}").render(x="<i>") == "&lt;i&gt;"


def test_img_file_url_and_relative_escape_are_not_opened(tmp_path):
    secret = tmp_path / "secret.svg"
    secret.write_text('<svg xmlns="http://www.w3.org/2000/svg" width="10" height="10"/>')
    inside = cert_render.TEMPLATES / "certificate.css"
    depth = len(cert_render.TEMPLATES.resolve().parts) - 1
    html = ('<html><body><p>x</p>'
            '<img src="file:///etc/passwd">'
            f'<img src="{secret.as_uri()}">'
            f'<img src="{"../" * depth}etc/passwd">'
            f'<img src="{inside.as_uri()}">'            # control: allowed, so it is opened
            '</body></html>')
    with recording_opens() as opened:
        cert_render.html_to_pdf(html, variant=None)
        opened = list(opened)
    assert "/etc/passwd" not in opened
    assert str(secret.resolve()) not in opened
    assert str(inside.resolve()) in opened


def test_http_references_are_not_fetched(http_server):
    url, hits = http_server
    html = (f'<html><head><link rel="stylesheet" href="{url}/a.css">'
            f'<style>@import url("{url}/b.css"); body {{ background: url("{url}/c.png"); }}'
            '</style></head>'
            f'<body><p>x</p><img src="{url}/d.png"><object data="{url}/e"></object>'
            f'<a href="{url}/f">link</a></body></html>')
    pdf = cert_render.html_to_pdf(html, variant=None)
    assert hits == []
    assert "FETCHED-FROM-NETWORK" not in " ".join(cert_pdf.pdf_page_texts(pdf))
    # control: the server does answer
    assert b"FETCHED" in urllib.request.urlopen(f"{url}/control", timeout=5).read()
    assert hits == ["/control"]


# --- no shell built from data -----------------------------------------------------------------

def product_files():
    files = sorted((ROOT / "scripts").rglob("*.py"))
    files += sorted((ROOT / "workflow").rglob("*.smk")) + [ROOT / "Snakefile"]
    return [p for p in files if "__pycache__" not in p.parts]


def test_no_shell_commands_anywhere():
    for p in product_files():
        src = p.read_text()
        for pat in (r"\bos\.system\s*\(", r"\bos\.popen\s*\(", r"shell\s*=\s*True",
                    r"subprocess\.(getoutput|getstatusoutput)\s*\(", r"\beval\s*\(",
                    r"\bexec\s*\("):
            assert not re.search(pat, src), f"{p.relative_to(ROOT)} matches {pat}"
        if p.suffix == ".smk" or p.name == "Snakefile":
            assert not re.search(r"^\s+(shell|run):", src, re.M), \
                f"{p.relative_to(ROOT)}: rules must use script:, not shell:/run:"


def test_subprocess_calls_never_take_a_command_string():
    """No subprocess call gets a command string (which a shell would parse); in the product
    package (scripts/accelcal, run on archive data) every call is a literal argument list."""
    for p in sorted((ROOT / "scripts").rglob("*.py")):
        product = "accelcal" in p.parts
        tree = ast.parse(p.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                    isinstance(node.func.value, ast.Name) and node.func.value.id == "subprocess":
                where = f"{p.relative_to(ROOT)}:{node.lineno}"
                assert node.args, where
                first = node.args[0]
                assert not isinstance(first, (ast.Constant, ast.JoinedStr, ast.BinOp)), \
                    f"{where}: command given as a string"
                if product:
                    assert isinstance(first, (ast.List, ast.Tuple)), f"{where}: not a literal list"
                for kw in node.keywords:
                    assert not (kw.arg == "shell" and getattr(kw.value, "value", True)), \
                        f"{where}: shell="
