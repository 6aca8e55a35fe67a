"""The HTML of `navcot report`: one page, no network, every outside string escaped.

`esc()` is the only way text reaches the page: instructions, options, model
output and file names all pass through `html.escape(quote=True)`, so a model
that writes `<script>` shows the characters instead of running them. Numbers
go into `data-v` attributes that the small inline script sorts by.
"""

from __future__ import annotations

import base64
import html
import re

METRIC_LABELS = (
    ("tl", "TL (m)"),
    ("ne", "NE (m)"),
    ("osr", "OSR"),
    ("sr", "SR"),
    ("spl", "SPL"),
    ("cls", "CLS"),
    ("ndtw", "nDTW"),
    ("sdtw", "SDTW"),
)

CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1240px;padding:16px;
color:#222;background:#fafafa}
h1{font-size:22px;margin:4px 0}h2{font-size:18px;border-bottom:2px solid #ddd;padding-bottom:3px;margin-top:28px}
h3{font-size:15px;margin:0 0 4px}code{font-size:12px;background:#eee;padding:0 3px;border-radius:3px}
.inputs{color:#555;font-size:12px}.metrics{border-collapse:collapse;margin:8px 0}
.metrics td,.metrics th{border:1px solid #ccc;padding:4px 10px;text-align:center}.metrics th{background:#eef}
.stats li{margin:2px 0}.charts{display:flex;flex-wrap:wrap;gap:10px}
.charts figure{margin:0;background:#fff;border:1px solid #ddd;padding:4px}
figcaption{font-size:12px;color:#555;max-width:470px}
#episode-table{border-collapse:collapse;font-size:12px;width:100%;background:#fff}
#episode-table th{position:sticky;top:0;background:#dde;cursor:pointer;user-select:none;padding:4px;
border:1px solid #bbc}
#episode-table th[aria-sort=ascending]::after{content:" \\25B2"}
#episode-table th[aria-sort=descending]::after{content:" \\25BC"}
#episode-table td{border:1px solid #ddd;padding:2px 6px;text-align:right}
#episode-table td:first-child,#episode-table td:nth-child(2){text-align:left}
.table-wrap{max-height:480px;overflow:auto;border:1px solid #ccc}
tr.ok td:nth-child(3){color:#1a7f37;font-weight:600}tr.fail td:nth-child(3){color:#b3261e;font-weight:600}
.episode{background:#fff;border:1px solid #ddd;border-radius:6px;padding:10px;margin:14px 0}
.instr{margin:2px 0 6px;font-style:italic}.epmetrics{font-size:12px;color:#444}
.ep-body{display:flex;flex-wrap:wrap;gap:14px;align-items:flex-start}.map{margin:0;flex:0 1 auto;max-width:100%}
.map img{max-width:100%;height:auto;border:1px solid #ccc}
.chain{flex:1 1 380px;margin:0;padding-left:0;list-style:none;min-width:0}
.step{border-left:4px solid #8bc48a;padding:4px 8px;margin-bottom:8px;background:#f7fbf7}
.step.bad{border-left-color:#e4572e;background:#fdf3f0}.step.off{border-left-color:#e0a030;background:#fdf8ee}
.step-head{font-weight:600;font-size:13px}.verdict{padding:0 5px;border-radius:3px;background:#e3f1e3}
.bad .verdict{background:#f7d3c9}.off .verdict{background:#f5e3bd}
.options{margin:3px 0;padding-left:18px;font-size:12px}.options li.chosen{font-weight:600}
.tag{font-size:10px;border-radius:3px;padding:0 4px;margin-left:4px;font-weight:400;color:#fff}
.tag.chosen{background:#e4572e}.tag.expert{background:#2e9e44}.tag.fo{background:#3b6fb6}
dl{display:grid;grid-template-columns:max-content 1fr;gap:1px 8px;margin:3px 0;font-size:12px}dt{color:#666}dd{margin:0}
.warn{color:#b3261e;font-weight:600}
pre{white-space:pre-wrap;word-break:break-word;font-size:11px;background:#f2f2f2;padding:4px;margin:2px 0}
.none{color:#888}.options img.view{display:block;margin:2px 0 4px;border:1px solid #bbb;max-width:224px;height:auto}
"""

# Sorts the episode table by a header click; cells carry their sort key in data-v.
SORT_JS = """
(function(){
  var table=document.getElementById('episode-table'); if(!table) return;
  var heads=table.tHead.rows[0].cells, body=table.tBodies[0];
  function key(row,i,num){var v=row.cells[i].getAttribute('data-v');
    if(num){return v===''||v===null?NaN:parseFloat(v);} return v||'';}
  Array.prototype.forEach.call(heads,function(th,i){
    th.addEventListener('click',function(){
      var num=th.getAttribute('data-type')==='num';
      var asc=th.getAttribute('aria-sort')!=='ascending';
      Array.prototype.forEach.call(heads,function(h){h.removeAttribute('aria-sort');});
      th.setAttribute('aria-sort',asc?'ascending':'descending');
      var rows=Array.prototype.slice.call(body.rows);
      rows.sort(function(a,b){var x=key(a,i,num),y=key(b,i,num);
        if(num){if(isNaN(x)&&isNaN(y))return 0; if(isNaN(x))return 1; if(isNaN(y))return -1;}
        var c=x<y?-1:(x>y?1:0); return asc?c:-c;});
      rows.forEach(function(r){body.appendChild(r);});
    });
  });
})();
"""


def esc(text) -> str:
    return html.escape("" if text is None else str(text), quote=True)


def img(png: bytes, alt: str) -> str:
    return f'<img alt="{esc(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'


def anchor(k: int, instr_id: str) -> str:
    return f"ep-{k}-" + re.sub(r"[^A-Za-z0-9_-]", "_", instr_id)


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.1f}%"


def _metrics_table(m: dict) -> str:
    head = "".join(f"<th>{esc(lab)}</th>" for _, lab in METRIC_LABELS)
    cells = "".join(f"<td>{m[k]:.2f}</td>" for k, _ in METRIC_LABELS)
    return f'<table class="metrics"><tr><th>episodes</th>{head}</tr><tr><td>{m["_n"]}</td>{cells}</tr></table>'


def _imaginations(d: dict) -> str:
    """How varied the agent's imaginations are; a collapse (one imagination in half the steps or more) in red."""
    if not d["top"]:
        return "imaginations: none read"
    top = ", ".join(f"{esc(k)} {v}" for k, v in d["top"])
    line = (
        f"imaginations: {d['distinct']} distinct over {d['steps'] - d['missing']} steps, entropy "
        f"{d['entropy_bits']} bits (most frequent: {top})"
    )
    if d["collapsed"]:
        line += (
            f" <b style=\"color:#c0392b\">collapsed: '{esc(d['top'][0][0])}' in {100 * d['top_share']:.0f}% "
            "of the steps, whatever the agent sees (it learnt the answer format, not the task)</b>"
        )
    return line


def _stats(s: dict) -> str:
    res = ", ".join(f"{esc(k)}: {v}" for k, v in s["resolutions"].items()) or "–"
    fo = s["fo_action_disagreements"], s["fo_action_checked"]
    items = [
        f"{s['steps']} steps in {s['episodes']} episodes ({s['episodes_without_reasoning']} without reasoning lines)",
        f"parse failures (as <code>navcot rollout</code> counts them: any status but ok): {s['parse_failures']} steps"
        + (
            " (" + ", ".join(f"{esc(k)}: {v}" for k, v in s.get("failures", {}).items()) + ")"
            if s.get("failures")
            else ""
        )
        + f"; actions resolved by: {res}",
        f"imagination matched {esc(s['imagination_match_source'])}: {_pct(s['imagination_match_rate'])} of steps",
        _imaginations(s["imaginations"]),
        f"filtered observation names a different option than the action: {fo[0]} of {fo[1]} steps where it names one"
        f" (then the filtered observation was the ground-truth option {s['fo_disagree_fo_right']} times, "
        f"the action {s['fo_disagree_action_right']} times)",
        f"episodes whose action left the ground-truth path at least once: {s['left_gt_episodes']}",
    ]
    if "sampled_steps" in s:
        items.append(
            f"sampled steps: {s['sampled_steps']}; verification overruled the majority {s['overruled']} times "
            f"(to the ground-truth option {s['overruled_to_expert']} times, away from it "
            f"{s['overruled_from_expert']} times)"
        )
    return '<ul class="stats">' + "".join(f"<li>{x}</li>" for x in items) + "</ul>"


TABLE_COLS = (
    ("instr_id", "instr_id", "str"),
    ("scan", "scan", "str"),
    ("sr", "SR", "num"),
    ("ne", "NE", "num"),
    ("ndtw", "nDTW", "num"),
    ("spl", "SPL", "num"),
    ("tl", "TL", "num"),
    ("gt_length", "GT len", "num"),
    ("moves", "moves", "num"),
    ("steps", "steps", "num"),
    ("parse_failures", "parse fail", "num"),
    ("fo_disagreements", "FO≠act", "num"),
    ("left_gt_at", "left GT at", "num"),
)


def _cell(key: str, v, link: str | None = None) -> str:
    if v is None:
        return '<td data-v="">–</td>'
    if isinstance(v, float):
        shown = f"{v:.0f}" if key == "sr" else f"{v:.2f}"
        return f'<td data-v="{v:.6g}">{shown}</td>'
    if link:
        return f'<td data-v="{esc(v)}"><a href="#{link}">{esc(v)}</a></td>'
    return f'<td data-v="{esc(v)}">{esc(v)}</td>'


def _episode_table(rows: list[dict]) -> str:
    head = "".join(f'<th data-type="{t}" title="click to sort">{esc(lab)}</th>' for _, lab, t in TABLE_COLS)
    body = []
    for k, r in enumerate(rows):
        cls = "ok" if r["sr"] else "fail"
        cells = "".join(
            _cell(key, r[key], anchor(k, r["instr_id"]) if key == "instr_id" else None) for key, _, _ in TABLE_COLS
        )
        body.append(f'<tr class="{cls}">{cells}</tr>')
    return (
        f'<div class="table-wrap"><table id="episode-table"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table></div>"
    )


def _option_text(o: dict, urls: dict) -> str:
    """An option's text, then the thumbnail of the view the rollout showed for it (a text rollout's: none)."""
    ref = tuple(o["view"]) if o.get("view") else None
    if ref is None or ref not in urls:
        return esc(o["text"])
    name = "view " + "/".join(map(str, ref))
    return f'{esc(o["text"])}<img class="view" alt="{esc(name)}" title="{esc(name)}" src="{urls[ref]}">'


def _step(s: dict, urls: dict) -> str:
    cls = "bad" if s["left_gt"] else ("off" if s["verdict"] in ("off path", "stops off path") else "")
    opts = []
    for o in s["options"]:
        letter = str(o["letter"])
        tags = ""
        if letter == s["action"]:
            tags += '<span class="tag chosen">action</span>'
        if letter == s["expert_letter"]:
            tags += '<span class="tag expert">ground truth</span>'
        if letter == s["fo_letter"]:
            tags += '<span class="tag fo">filtered</span>'
        chosen = ' class="chosen"' if letter == s["action"] else ""
        opts.append(f"<li{chosen}><b>{esc(letter)}.</b> {_option_text(o, urls)}{tags}</li>")
    warn = ' <span class="warn">≠ action</span>' if s["fo_disagrees"] else ""
    what = "a landmark" if s["match_kind"] == "landmark" else "the instruction"
    match = {True: f" (matches {what})", False: f" (not in {what})", None: ""}[s["imagination_match"]]
    parse = "" if not s["parse_failed"] else f' <span class="warn">parse: {esc(s["status"] or "failed")}</span>'
    how = f"resolution: {esc(s['resolution'] or '?')}; parsed action: {esc(s['parsed_action'] or '–')}"
    return (
        f'<li class="step {cls}"><div class="step-head">Step {s["step"]} · at <code>{esc(s["viewpoint"][:8])}</code> · '
        f'<span class="verdict">{esc(s["verdict"])}</span></div>'
        f'<ul class="options">{"".join(opts)}</ul>'
        f"<dl><dt>Imagination</dt><dd>{esc(s['imagination']) or '<span class=none>–</span>'}{match}</dd>"
        f"<dt>Filtered observation</dt><dd>{esc(s['filtered_observation']) or '<span class=none>–</span>'}{warn}</dd>"
        f"<dt>Action</dt><dd><b>{esc(s['action'] or '–')}</b> ({how}){parse}</dd></dl>"
        f"{_samples(s)}"
        f"<details><summary>raw output</summary><pre>{esc(s['raw_output'])}</pre></details></li>"
    )


def _samples(s: dict) -> str:
    """--samples K: the candidates, their votes and what each verifier said; empty for a greedy step."""
    sel = s.get("selection")
    if not sel:
        return ""
    votes = ", ".join(f"{esc(a)}: {n}" for a, n in sel["votes"].items())
    rows = []
    for a, c in (sel.get("checks") or {}).items():
        mev = "–" if c["mev"] is None else ("recovered" if c["mev"] else f"not recovered ({esc(c['mev_answer'])})")
        score = sel["scores"].get(a, 0)
        rows.append(f"<li><b>{esc(a)}</b>: TFV P(True) {c['tfv_p_true']:.2f}; MEV {mev}; score {score:g}</li>")
    over = ' <span class="warn">verification overruled the majority</span>' if sel["overruled"] else ""
    imag = "; ".join(f"{esc(x['action'])} ({esc(x['imagination'] or '–')})" for x in s["samples"])
    return (
        f"<details><summary>{len(s['samples'])} samples · {esc(sel['method'])} · votes {votes}"
        f" · majority {esc(sel['majority'])}{over}</summary><p>samples (action, imagination): {imag}</p>"
        f"<ul>{''.join(rows)}</ul></details>"
    )


def _episode(k: int, r: dict, png: bytes, urls: dict) -> str:
    m = " · ".join(f"{lab} {r[key]:.2f}" for key, lab in METRIC_LABELS if key in ("ne", "tl", "spl", "ndtw"))
    verdict = "success" if r["sr"] else "failure"
    lms = f" · landmarks: {esc(', '.join(r['landmarks']))}" if r["landmarks"] else ""
    chain = "".join(_step(s, urls) for s in r["chain"]) or '<li class="none">no reasoning lines for this episode</li>'
    return (
        f'<section class="episode" id="{anchor(k, r["instr_id"])}"><h3>{esc(r["instr_id"])} · {esc(r["scan"])} · '
        f"{verdict}</h3>"
        f'<p class="instr">{esc(r["instruction"])}</p>'
        f'<p class="epmetrics">{m} · GT length {r["gt_length"]:.2f} m · {r["moves"]} moves{lms}</p>'
        f'<div class="ep-body"><figure class="map">{img(png, "map of " + r["instr_id"])}</figure>'
        f'<ol class="chain">{chain}</ol></div></section>'
    )


def render_page(
    title: str,
    inputs: dict,
    summary: dict,
    charts: list[tuple[str, bytes, str]],
    rows: list[dict],
    maps: list[bytes],
    view_urls: dict | None = None,
) -> str:
    """The whole page as one string; charts: (name, png, caption); maps[k] belongs to rows[k]; view_urls: a
    visual rollout's (scan, viewpoint, view) -> data URL (`report_views`), shown in its options."""
    ins = " · ".join(f"{esc(k)}: <code>{esc(v)}</code>" for k, v in inputs.items())
    figs = "".join(f"<figure>{img(png, name)}<figcaption>{esc(cap)}</figcaption></figure>" for name, png, cap in charts)
    metrics = dict(summary["metrics"], _n=summary["episodes"])
    return (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>'
        f'<meta name="viewport" content="width=device-width,initial-scale=1"><style>{CSS}</style></head><body>'
        f'<h1>{esc(title)}</h1><p class="inputs">{ins}</p>'
        f'<section id="summary"><h2>Summary</h2>{_metrics_table(metrics)}{_stats(summary)}'
        f'<div class="charts">{figs}</div></section>'
        f'<section id="episodes"><h2>Episodes ({len(rows)})</h2>{_episode_table(rows)}</section>'
        + "".join(_episode(k, r, maps[k], view_urls or {}) for k, r in enumerate(rows))
        + f"<script>{SORT_JS}</script></body></html>\n"
    )
