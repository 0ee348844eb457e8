"""What a Digital Calibration Certificate needs beyond results.json: who and where.

The DCC (PTB schema 3.1.2) requires, for the laboratory and for the customer, a
name, an e-mail address and a location, and a country code for the calibration
(``coreData``).  lot.yaml names at most the customer; the rest is the laboratory's
configuration (``config/config.yaml``, block ``dcc``; docs/certificates.md, "Digital
Calibration Certificate"):

* ``dcc.country_code`` (ISO 3166-1 alpha-2) and ``dcc.language`` (ISO 639-1);
* ``dcc.laboratory``: ``email``, ``city``, optional ``code`` (accreditation) --
  the name and address are ``laboratory.name`` / ``laboratory.address``;
* ``dcc.manufacturer``: the item's manufacturer (``name``, optional ``city``,
  ``country_code``);
* ``dcc.customer``: the contact of a lot whose lot.yaml names no customer;
  ``dcc.customers``: the contact of each customer lot.yaml may name, by that name.

A missing or malformed key is a :class:`DccConfigError` naming the config key (and
the lot whose lot.yaml names a customer without a contact): a fault of the
installation, like a signing key that cannot be used -- the job fails loudly, nothing
is registered, and no certificate already issued is withdrawn (a rejection would
withdraw them; the data are not at fault).  The config schema
(workflow/schemas/config.schema.yaml) requires the global keys, so Snakemake refuses
such a configuration before any job.
"""
from __future__ import annotations

import re


class DccConfigError(RuntimeError):
    """The configuration lacks what the Digital Calibration Certificate requires."""


_COUNTRY = re.compile(r"\A[A-Z]{2}\Z")
_LANG = re.compile(r"\A[a-z]{2}\Z")


def _text(block, key, where, problems, required=True):
    v = (block or {}).get(key)
    if v is None or (isinstance(v, str) and not v.strip()):
        if required:
            problems.append(f"config {where}.{key} is not set (required by the Digital "
                            "Calibration Certificate)")
        return None
    if not isinstance(v, str):
        problems.append(f"config {where}.{key} must be text, not {type(v).__name__}")
        return None
    return v


def _country(block, key, where, problems, required=True):
    v = _text(block, key, where, problems, required)
    if v is not None and not _COUNTRY.match(v):
        problems.append(f"config {where}.{key} {v!r} is not an ISO 3166-1 alpha-2 code "
                        "(two capital letters, e.g. DE)")
        return None
    return v


def _contact(block, where, problems, name=None):
    """{name, email, city, country_code} of a contact block of the config."""
    if not isinstance(block, dict):
        problems.append(f"config {where} is not set: name, email, city and country_code "
                        "of the contact (required by the Digital Calibration Certificate)")
        return None
    c = {"name": name if name is not None else _text(block, "name", where, problems),
         "email": _text(block, "email", where, problems),
         "city": _text(block, "city", where, problems),
         "country_code": _country(block, "country_code", where, problems)}
    return None if None in c.values() else c


def contacts(meta, cfg):
    """The laboratory, customer and manufacturer of the DCC, checked.

    Parameters
    ----------
    meta : dict
        lot.yaml (``customer`` optional).
    cfg : dict
        Pipeline configuration (``laboratory``, ``dcc``).

    Returns
    -------
    dict
        ``country_code``, ``language``, ``laboratory`` {name, address, email, city,
        country_code, code}, ``customer`` {name, email, city, country_code},
        ``manufacturer`` {name, city, country_code}.

    Raises
    ------
    DccConfigError
        Naming every missing or malformed config key (and the lot, where lot.yaml's
        customer has no contact in ``dcc.customers``).
    """
    problems = []
    d = cfg.get("dcc")
    if not isinstance(d, dict):
        raise DccConfigError("config dcc is not set: the Digital Calibration Certificate "
                             "needs dcc.country_code, dcc.language, dcc.laboratory, "
                             "dcc.manufacturer and dcc.customer (docs/certificates.md)")
    country = _country(d, "country_code", "dcc", problems)
    lang = _text(d, "language", "dcc", problems)
    if lang is not None and not _LANG.match(lang):
        problems.append(f"config dcc.language {lang!r} is not an ISO 639-1 code (two small "
                        "letters, e.g. en)")
    lab_cfg = cfg.get("laboratory") or {}
    lab = {"name": _text(lab_cfg, "name", "laboratory", problems),
           "address": _text(lab_cfg, "address", "laboratory", problems, required=False),
           "email": _text(d.get("laboratory"), "email", "dcc.laboratory", problems),
           "city": _text(d.get("laboratory"), "city", "dcc.laboratory", problems),
           "code": _text(d.get("laboratory"), "code", "dcc.laboratory", problems,
                         required=False),
           "country_code": country}
    man = d.get("manufacturer")
    manufacturer = {"name": _text(man, "name", "dcc.manufacturer", problems),
                    "city": _text(man, "city", "dcc.manufacturer", problems, required=False),
                    "country_code": _country(man, "country_code", "dcc.manufacturer",
                                             problems, required=False)}
    named = meta.get("customer")
    if named is None:
        customer = _contact(d.get("customer"), "dcc.customer", problems)
    else:
        entry = (d.get("customers") or {}).get(named)
        if entry is None:
            problems.append(f"lot {meta.get('lot')!r}: lot.yaml customer {named!r} has no "
                            "contact in config dcc.customers (email, city, country_code under "
                            "the customer's name), required by the Digital Calibration "
                            "Certificate")
            customer = None
        else:
            customer = _contact(entry, f"dcc.customers[{named!r}]", problems, name=named)
    if problems:
        raise DccConfigError("; ".join(problems))
    return {"country_code": country, "language": lang, "laboratory": lab,
            "customer": customer, "manufacturer": manufacturer}
