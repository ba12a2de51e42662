"""Held-out scores per preset (docs/results.md, "Presets"): ``python bench/presets_heldout.py FIT.json K1 K2 …``
over ``recordings/i28-rK.mcap``, FIT.json written by ``hcviz tune … --preset hcviz``.
paper: hcviz evaluate --preset paper; hcviz (held out): each office with the values its fold fitted
on the other offices (the tune file's cross_validation folds), over the hcviz preset."""

import json
import subprocess
import sys

fit = json.load(open(sys.argv[1]))
folds = fit["provenance"]["scores"]["cross_validation"]["folds"]
ks = sys.argv[2:]


def ev(rec, *args):
    out = subprocess.run(
        [".venv/bin/hcviz", "evaluate", rec, "--json", *args], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out)


rows = {"paper": [], "hcviz": []}
for k in ks:
    rec = f"recordings/i28-r{k}.mcap"
    fold = next(f for f in folds if rec in f["scored_on"])
    sections = {}
    for key, v in fold["values"].items():
        s, n = key.split(".")
        sections.setdefault(s, {})[n] = v
    pf = f"{sys.argv[1]}.fold-r{k}.json"
    json.dump({"preset": "hcviz", **sections}, open(pf, "w"))
    for name, args in (("paper", ["--preset", "paper"]), ("hcviz", ["--params", pf])):
        d = ev(rec, *args)
        r, den = d["regions"], d["density"]
        row = dict(
            k=k,
            cov=r["reference_covered"],
            ref=r["reference"],
            extra=r["extra"],
            unexpl=r.get("extra_unexplained"),
            iou=r["mean_iou"],
            wn=den["within"] + den["near"],
            peaks=den["peaks"],
            unused=d.get("usage", {}).get("unused", 0),
        )
        rows[name].append(row)
        print(name, row, flush=True)
for name, rs in rows.items():
    n = len(rs)
    print(
        f"{name}: covered {sum(r['cov'] for r in rs)}/{sum(r['ref'] for r in rs)}, extra {sum(r['extra'] for r in rs)} "
        f"({sum(r['extra'] for r in rs) / n:.1f}/floor, unexplained {sum(r['unexpl'] or 0 for r in rs)}), "
        f"mean IoU {sum(r['iou'] for r in rs) / n:.3f}, peaks within+near {sum(r['wn'] for r in rs)}/{sum(r['peaks'] for r in rs)} "
        f"= {sum(r['wn'] for r in rs) / max(1, sum(r['peaks'] for r in rs)):.2f}, unused {sum(r['unused'] for r in rs)}"
    )
json.dump(rows, open(sys.argv[1] + ".heldout.json", "w"), indent=1)
