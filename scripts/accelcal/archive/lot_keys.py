"""Unknown keys of lot.yaml, refused by name (issue 23, item 2).

The lot schema (workflow/schemas/lot.schema.yaml) closes the top level,
``stand``, ``stand.uncertainty`` and each serial's entry with
``additionalProperties: false``: a key that neither the archive format nor the
schema defines is an error, because a misspelt limit (``voltmeter_pct_of_rnage``)
would otherwise drop out of the uncertainty budget and lower U.  This module
turns the schema's one "additional properties" error per mapping into one
reason per unknown key, with the key's line and the nearest valid name.
"""
from __future__ import annotations

import difflib


def nearest_name(key, valid):
    """The valid name closest to ``key`` (difflib ratio >= 0.6, case folded), or None.

    Parameters
    ----------
    key : str
        The key as written in lot.yaml.
    valid : iterable of str
        The names the schema defines at that place.

    Returns
    -------
    str or None
    """
    valid = sorted(valid)
    folded = {v.lower(): v for v in valid}
    hit = difflib.get_close_matches(str(key).lower(), list(folded), n=1, cutoff=0.6)
    return folded[hit[0]] if hit else None


def unknown_key_reasons(err, line_of):
    """One (path, line, message) per key that ``err`` (additionalProperties) found unknown.

    Parameters
    ----------
    err : jsonschema.ValidationError
        An error with ``validator == "additionalProperties"``; ``err.instance``
        is the mapping, ``err.schema["properties"]`` the names it may hold.
    line_of : callable
        ``line_of(path tuple) -> int or None``: the 1-based line of a key in
        lot.yaml.

    Returns
    -------
    list of (tuple, int or None, str)
        The key's path (the mapping's path + the key), its line and the
        message, in the order the keys appear in the file.
    """
    valid = set(err.schema.get("properties", {}))
    where = "/".join(str(p) for p in err.path)
    out = []
    for key in err.instance:
        if key in valid:
            continue
        path = tuple(err.path) + (key,)
        near = nearest_name(key, valid)
        hint = (f"did you mean {near}?" if near is not None else
                "the keys defined here are " + ", ".join(sorted(valid)))
        place = f"under {where}" if where else "at the top level"
        out.append((path, line_of(path),
                    f"lot.yaml: unknown key {str(key)!r} {place} ({hint}); a key that the "
                    "archive format does not define is never ignored: a misspelt limit "
                    "would silently drop out of the uncertainty budget"))
    return sorted(out, key=lambda t: (t[1] is None, t[1] or 0))
