#!/usr/bin/env python3
"""Merge rate tables of one case that `dem rates` computed class by class into one table.

usage: bench/dem/merge_rates.py TABLE.toml ... > MERGED.toml   (standard library only)

`dem rates` takes one list of openings for all its classes, so B at 26-30 mm and C at
28-32 mm are two runs and two files; `analyze --rates` reads one. The tables must agree
on the source, the engine version, the seed and the case text (the
same model and set-up; only its "up to N spheres", which follows the class, may differ,
and the merged text gives the largest N); otherwise the merge refuses, naming the file and the field, as a
merged table must not hide a mixture of cases. An entry (class, slope, opening) given by
two tables is refused too. The merged provenance's command is the tables' commands
joined by " && ", so the merged file still says how to recompute it, and its
inputs_sha256 (each table's cache key, which covers its classes and openings) the keys
joined by " + " (docs/dem.md, session 34).
"""
import re
import sys
import tomllib

SAME = ("source", "version", "seed")
# The case text names the largest case's sphere count, which differs between classes.
SPHERES = re.compile(r"up to (\d+) spheres")


def text(v):
    """A TOML value as text: strings quoted with escapes, numbers and booleans as-is."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v)
    return str(v)


def main(paths):
    if len(paths) < 2:
        sys.exit("usage: merge_rates.py TABLE.toml TABLE.toml ... > MERGED.toml")
    tables = []
    for p in paths:
        try:
            with open(p, "rb") as f:
                tables.append((p, tomllib.load(f)))
        except (OSError, tomllib.TOMLDecodeError) as e:
            sys.exit(f"{p}: {e}")
    first_path, first = tables[0]
    prov = dict(first.get("provenance", {}))
    for p, t in tables[1:]:
        other = t.get("provenance", {})
        for key in SAME:
            if other.get(key) != prov.get(key):
                sys.exit(
                    f"{p}: provenance.{key} differs from {first_path}'s: "
                    f"{other.get(key)!r} against {prov.get(key)!r}"
                )
        a, b = other.get("case", ""), prov.get("case", "")
        if SPHERES.sub("", a) != SPHERES.sub("", b):
            sys.exit(f"{p}: provenance.case differs from {first_path}'s: {a!r} against {b!r}")
    counts = [int(n) for _, t in tables for n in SPHERES.findall(t["provenance"]["case"])]
    if counts:
        prov["case"] = SPHERES.sub(f"up to {max(counts)} spheres", prov["case"])
    prov["inputs_sha256"] = " + ".join(t["provenance"]["inputs_sha256"] for _, t in tables)
    prov["command"] = " && ".join(t["provenance"]["command"] for _, t in tables)
    seen = {}
    entries = []
    for p, t in tables:
        for i, e in enumerate(t.get("entry", [])):
            key = (e["class"], float(e["slope_deg"]), float(e["baffle_mm"]))
            if key in seen:
                sys.exit(f"{p}: entry {i + 1} {key} is also in {seen[key]}")
            seen[key] = p
            entries.append(e)
    out = ["[provenance]"] + [f"{k} = {text(v)}" for k, v in prov.items()]
    for e in entries:
        out += ["", "[[entry]]"] + [f"{k} = {text(v)}" for k, v in e.items()]
    print("\n".join(out))


if __name__ == "__main__":
    main(sys.argv[1:])
