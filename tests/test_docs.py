"""The documentation site builds without a warning, its getting-started example runs, and the
code cites the method page's equations (which exist) and nothing outside the repository."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_mkdocs_build_strict(tmp_path: Path) -> None:
    pytest.importorskip("mkdocs", reason="mkdocs is not installed (the docs extra)")
    pytest.importorskip("mkdocstrings", reason="mkdocstrings is not installed (the docs extra)")
    pytest.importorskip("material", reason="mkdocs-material is not installed (the docs extra)")
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "WARNING" not in proc.stderr, proc.stderr[-4000:]
    cli = (site / "cli" / "index.html").read_text()
    for command in ("netmorl train", "netmorl sweep", "netmorl reproduce paper", "netmorl front"):
        assert command in cli  # the help text of every command was generated
    study = (site / "study" / "index.html").read_text()
    assert "exact central MGDA" in study and "paper/plots/3_3_2_objectives.png" in study
    assert (site / "study" / "paper" / "plots" / "3_3_2_objectives.png").is_file()
    assert "preset" in (site / "gtmoac" / "index.html").read_text()
    method = (site / "method" / "index.html").read_text()
    assert "Pareto-stationary" in method and "(G.15)" in method


@pytest.mark.slow
def test_getting_started_example_runs() -> None:
    """The first custom environment of docs/index.md, executed as written."""
    text = (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1
    namespace: dict[str, object] = {}
    exec(compile(blocks[0], "docs/index.md", "exec"), namespace)  # noqa: S102
    state = namespace["state"]
    env = namespace["env"]
    assert state.theta.shape == (env.spec.n, env.spec.num_states, env.spec.num_actions)


# ---- citations ----------------------------------------------------------------------------
#: Where the code, its docs and its benchmarks live (generated study runs are data, not text).
CITING = ["src", "docs", "benchmarks", "tests", "README.md"]
TEXT_SUFFIXES = {".py", ".md", ".sh", ".js", ".yml", ".toml", ".txt"}
#: An equation label of docs/method.md: M (model), G (GT-MOAC), B (baselines), E (exact).
LABEL = re.compile(r"(?<![A-Za-z0-9_.])([MGBE])\.(\d+)\b")
#: The page defines a label where it tags a displayed equation, ``\text{(G.1)}``.
DEFINED = re.compile(r"\\text\{\(([MGBE])\.(\d+)\)\}")


def _text_files() -> list[Path]:
    files: list[Path] = []
    for name in CITING:
        path = ROOT / name
        candidates = [path] if path.is_file() else sorted(path.rglob("*"))
        files += [
            f for f in candidates
            if f.is_file() and f.suffix in TEXT_SUFFIXES
            and not any(part.endswith(".egg-info") or part in ("runs", "__pycache__")
                        for part in f.relative_to(ROOT).parts)
        ]
    return files


def _defined_labels() -> list[tuple[str, int]]:
    text = (ROOT / "docs" / "method.md").read_text(encoding="utf-8")
    return [(letter, int(number)) for letter, number in DEFINED.findall(text)]


def test_method_page_numbers_each_label_once_and_in_order() -> None:
    labels = _defined_labels()
    assert len(labels) == len(set(labels)), "a label is defined twice in docs/method.md"
    for letter in "MGBE":
        numbers = [number for first, number in labels if first == letter]
        assert numbers == list(range(1, len(numbers) + 1)), (letter, numbers)


def test_every_cited_equation_exists_on_the_method_page() -> None:
    defined = set(_defined_labels())
    assert len(defined) > 20
    missing = []
    for path in _text_files():
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for letter, number in LABEL.findall(line):
                if (letter, int(number)) not in defined:
                    missing.append(f"{path.relative_to(ROOT)}:{lineno}: {letter}.{number}")
    assert not missing, "labels cited but not defined in docs/method.md:\n" + "\n".join(missing)
    # The docstrings cite the page by name somewhere in every algorithm and evaluator module.
    for module in ("algos/gtmoac.py", "algos/moac.py", "algos/central.py", "exact.py"):
        assert "docs/method.md" in (ROOT / "src" / "netmorl" / module).read_text(encoding="utf-8")


def test_nothing_cites_the_external_spec_or_tracker_items() -> None:
    # Spelt so that this file does not match itself.
    spec = re.compile(r"\bDESIG[N]\b")
    tracker = re.compile(r"\b[Ii]ssues? #?\d|[(][Ii]ssue\b")
    hits = []
    for path in _text_files():
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if spec.search(line) or tracker.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_maths_renders_offline() -> None:
    """Every script the site loads is shipped in docs/ (MathJax included): no network."""
    text = (ROOT / "mkdocs.yml").read_text()
    scripts = re.findall(r"^extra_javascript:\n((?:  - .*\n)+)", text, re.M)
    assert scripts, "mkdocs.yml lists no extra_javascript"
    paths = [line.split("- ", 1)[1].split("#")[0].strip() for line in scripts[0].splitlines()]
    assert "javascripts/mathjax/tex-svg.js" in paths
    for path in paths:
        assert "://" not in path, path
        assert (ROOT / "docs" / path).is_file(), path
    shipped = ROOT / "docs" / "javascripts" / "mathjax" / "tex-svg.js"
    assert "MathJax" in shipped.read_text()[:200_000]


def test_readme_study_tables_are_the_committed_reports() -> None:
    """Every table row the README shows under a study heading is a row of the committed
    report it names, so the README cannot drift from what the command wrote."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## The paper's study", 1)[1].split("\n## ", 1)[0]
    report = (ROOT / "docs" / "study" / "paper" / "report.md").read_text()
    rows = [line for line in section.splitlines() if line.startswith("| ")]
    assert len(rows) >= 10
    for line in rows:
        assert line in report, line


# ---- the pages' maths --------------------------------------------------------------------
#: Code, where TeX-like text is not maths: fenced blocks and inline spans.
CODE = re.compile(r"^(`{3,}|~{3,}).*?^\1|`[^`\n]+`", re.M | re.S)
#: The maths of a page: ``\(...\)``, ``\[...\]``, ``$$...$$`` and ``$...$``.
MATHS = re.compile(r"\\\((.*?)\\\)|\\\[(.*?)\\\]|\$\$(.*?)\$\$|(?<![\\$])\$([^$]+?)\$", re.S)
#: Commands that open and close in pairs (``\left`` but not ``\leftarrow``).
PAIRS = [("left", "right"), ("lfloor", "rfloor"), ("lceil", "rceil"), ("begin", "end")]


def tex_problems(text: str) -> list[str]:
    """What would make MathJax fail on a page's ``text``: control characters (a backspace
    where ``\\b`` was written in a Python string), unpaired maths delimiters, and per formula
    unbalanced braces or an opening command without its closing one."""
    problems = [f"control character {ch!r} at offset {k}" for k, ch in enumerate(text)
                if ord(ch) < 32 and ch not in "\n\t" or ord(ch) == 127]  # fmt: skip
    prose = CODE.sub(" ", text)
    for opening, closing in ((r"\(", r"\)"), (r"\[", r"\]")):
        if prose.count(opening) != prose.count(closing):
            problems.append(f"{prose.count(opening)} {opening} but {prose.count(closing)} "
                            f"{closing}")
    leftover = MATHS.sub(" ", prose)
    if re.search(r"(?<!\\)\$", leftover):
        problems.append("a $ without its pair")
    for match in MATHS.finditer(prose):
        formula = next(group for group in match.groups() if group is not None)
        braces = re.sub(r"\\[{}]", "", formula)
        depth = 0
        for ch in braces:
            depth += {"{": 1, "}": -1}.get(ch, 0)
            if depth < 0:
                break
        if depth != 0:
            problems.append(f"unbalanced braces in {formula.strip()!r}")
        for opening, closing in PAIRS:
            counts = [len(re.findall(rf"\\{name}(?![A-Za-z])", formula))
                      for name in (opening, closing)]
            if counts[0] != counts[1]:
                problems.append(f"\\{opening} without \\{closing} in {formula.strip()!r}")
    return problems


def test_tex_problems_are_found_in_the_broken_forms_and_not_in_sound_ones() -> None:
    sound = r"bucket \(h(c) = \lfloor (c \bmod 2^{32}) / 2^{32-b} \rfloor\), $a_{i}$ and `\(x`"
    assert tex_problems(sound) == []
    broken = [sound.replace(r"\bmod", "\bmod"), sound.replace(r"\rfloor", "\n floor"),
              sound.replace("2^{32}", "2^{32"), sound.replace("$a_{i}$", "$a_{i}"),
              sound.replace(r"\)", "", 1), r"\[ \left( x \]"]  # fmt: skip
    for text in broken:
        assert tex_problems(text), text


@pytest.mark.parametrize("page", sorted((ROOT / "docs").rglob("*.md")),
                         ids=lambda p: str(p.relative_to(ROOT / "docs")))  # fmt: skip
def test_every_page_has_sound_maths_and_no_control_characters(page: Path) -> None:
    assert tex_problems(page.read_text(encoding="utf-8")) == [], page


def _readme_block(name: str) -> str:
    readme = (ROOT / "README.md").read_text()
    return readme.split(f"<!-- {name} -->\n", 1)[1].split(f"<!-- /{name} -->", 1)[0].strip()


def test_readme_truncation_training_table_is_generated_from_the_study_json() -> None:
    """The README's training table of the truncation study is what
    ``training_summary`` makes of the committed ``truncation.json``: numbers the runs gave."""
    import json

    from netmorl.experiments.studies.truncation import training_summary

    payload = json.loads((ROOT / "docs/study/truncation/truncation.json").read_text())
    assert _readme_block("truncation-training") == training_summary(payload)


def test_readme_kappa_table_is_generated_from_the_benchmark_json() -> None:
    """The README's κ table is ``benchmarks/kappa_samples.py``'s table of its committed
    JSON (``--table-from``)."""
    import json

    from benchmarks.kappa_samples import table

    rows = json.loads((ROOT / "benchmarks/results/kappa-samples.json").read_text())["rows"]
    assert _readme_block("kappa-samples") == table(rows)


def test_host_throughput_table_is_generated_from_the_benchmark_json() -> None:
    """docs/envs/host.md's speed table is ``benchmarks/host_throughput.py``'s table of its
    two committed result files (``--table-from``)."""
    import json

    from benchmarks.host_throughput import table

    page = (ROOT / "docs/envs/host.md").read_text()
    block = page.split("<!-- host-throughput -->\n", 1)[1].split("<!-- /host-throughput -->")[0]
    results = [json.loads((ROOT / f"benchmarks/results/host-throughput-{name}.json").read_text())
               for name in ("b8", "b32")]
    assert block.strip() == table(results)


def test_gtmoac_shrink_table_is_generated_from_the_benchmark_json() -> None:
    """The κ table of the shrunk critic in docs/gtmoac.md is ``benchmarks/kappa_samples.py``'s
    table of its six committed JSON files (``--table-from``) and its ``--ceiling`` line."""
    from benchmarks.kappa_samples import ceiling_line, merged, table

    results = ROOT / "benchmarks/results"
    rows = merged([results / f"kappa-samples{name}.json"
                   for name in ("", "-shrink", "-contrast", "-contrast-pairwise-t-k0",
                                "-contrast-pairwise-t", "-contrast-pairwise-t-k2")])
    page = (ROOT / "docs/gtmoac.md").read_text()
    block = page.split("<!-- kappa-shrink -->\n", 1)[1].split("<!-- /kappa-shrink -->", 1)[0]
    assert block.strip() == table(rows) + "\n\n" + ceiling_line(["5-5-5-3", "4-3-1"])


def test_gtmoac_eta_table_is_generated_from_the_benchmark_json() -> None:
    """docs/gtmoac.md's λ-momentum table is ``benchmarks/kappa_samples.py``'s table of its
    committed JSON, and the rows its prose and docs/truncation.md compare hold those
    medians."""
    import json

    import numpy as np

    from benchmarks.kappa_samples import table

    rows = json.loads((ROOT / "benchmarks/results/kappa-samples-eta.json").read_text())["rows"]
    assert _page_block("docs/gtmoac.md", "kappa-eta") == table(rows)
    median = {(r["network"], r["variant"], r["kappa"]): (float(np.median(r["gap"])),
                                                         float(np.median(r["hypervolume"])))
              for r in rows}
    best = median[("4-3-1", "pairwise-t-contrast-64-split-eta-0.3", 2)]
    zero = median[("4-3-1", "pairwise-t-split-eta-0.3", 0)]
    assert (round(best[0], 4), round(zero[0], 4)) == (0.0006, 0.002)
    assert (round(best[1], 3), round(zero[1], 3)) == (1.427, 1.428)
    one = median[("5-5-5-3", "pairwise-t-contrast-64-split-eta-0.3", 1)]
    assert (round(one[0], 4), round(one[1], 3)) == (0.0033, 1.653)
    # docs/truncation.md's comparison at the default's η_λ = 0.1 on 4-3-1
    slow = {(r["variant"], r["kappa"]): (round(float(np.median(r["gap"])), 4),
                                         round(float(np.median(r["hypervolume"])), 3))
            for name in ("-k0", "-k2")
            for r in json.loads((ROOT / f"benchmarks/results/kappa-samples-contrast-pairwise-t"
                                 f"{name}.json").read_text())["rows"] if r["network"] == "4-3-1"}
    assert slow[("pairwise-t-contrast-64-split", 2)] == (0.0019, 1.418)
    assert slow[("pairwise-t-split", 0)] == (0.002, 1.338)


def test_gtmoac_ridge_diagnosis_tables_are_generated_from_the_benchmark_json() -> None:
    """docs/gtmoac.md's diagnosis of the ridge with ``pairwise-t`` is
    ``benchmarks/ridge_contrast.py``'s ``--table-from`` of its committed diagnosis JSON, and
    its training table the ``--train-table-from`` of the truncation study's JSON and its own."""
    import json

    from benchmarks.ridge_contrast import diagnosis_table, train_table

    results = ROOT / "benchmarks/results"
    rows = json.loads((results / "ridge-diagnosis.json").read_text())["rows"]
    assert _page_block("docs/gtmoac.md", "ridge-diagnosis") == diagnosis_table(rows)
    study = json.loads((ROOT / "docs/study/truncation/truncation.json").read_text())
    ours = json.loads((results / "ridge-contrast-train.json").read_text())["rows"]
    assert _page_block("docs/gtmoac.md", "ridge-contrast-train") == train_table(study, ours)


def test_gtmoac_defaults_table_is_generated_from_the_benchmark_json() -> None:
    """The defaults sweep's table in docs/gtmoac.md is ``benchmarks/defaults_sweep.py``'s
    table of its four committed JSON files (``--table-from``) and the ``--ceiling`` line of
    ``benchmarks/kappa_samples.py``."""
    from benchmarks.defaults_sweep import table
    from benchmarks.kappa_samples import ceiling_line, merged

    results = ROOT / "benchmarks/results"
    rows = merged([results / f"{name}.json" for name in (
        "defaults-sweep", "defaults-sweep-equal-episodes", "defaults-sweep-contrast",
        "defaults-sweep-contrast-equal-episodes")])
    page = (ROOT / "docs/gtmoac.md").read_text()
    block = page.split("<!-- defaults-sweep -->\n", 1)[1].split("<!-- /defaults-sweep -->", 1)[0]
    assert block.strip() == table(rows) + "\n\n" + ceiling_line(["3-3-2", "5-5-5-3", "4-3-1"])


def _page_block(page: str, name: str) -> str:
    text = (ROOT / page).read_text()
    return text.split(f"<!-- {name} -->\n", 1)[1].split(f"<!-- /{name} -->", 1)[0].strip()


def test_truncation_kappa_limit_tables_are_generated_from_the_benchmark_json() -> None:
    """docs/truncation.md's exact κ limits are ``benchmarks/kappa_limit.py``'s two tables
    (``--table-from ... --samples ... --variant local-split``) of the committed JSON."""
    import json

    from benchmarks.kappa_limit import relative_table, table

    results = ROOT / "benchmarks/results"
    limits = [r for name in ("kappa-limit", "kappa-limit-1000")
              for r in json.loads((results / f"{name}.json").read_text())["rows"]]
    samples = [r for name in ("kappa-samples", "kappa-explore-b256")
               for r in json.loads((results / f"{name}.json").read_text())["rows"]
               if r["variant"] == "local-split"]
    expected = table(limits) + "\n\n" + relative_table(limits, samples)
    assert _page_block("docs/truncation.md", "kappa-limit") == expected


def test_truncation_kappa_ridge_tables_are_generated_from_the_benchmark_json() -> None:
    """docs/truncation.md's B = 256 and ridge-sweep tables are ``benchmarks/kappa_samples.py``'s
    tables of the committed JSON files (``--table-from``)."""
    from benchmarks.kappa_samples import merged, table

    results = ROOT / "benchmarks/results"
    explore = merged([results / "kappa-explore-b256.json", results / "kappa-explore-ridge.json"])
    assert _page_block("docs/truncation.md", "kappa-explore-ridge") == table(explore)
    final = merged([results / "kappa-samples-ridge.json"])
    assert _page_block("docs/truncation.md", "kappa-ridge") == table(final)


def test_traffic_learning_table_is_generated_from_the_benchmark_json() -> None:
    """docs/envs/traffic.md's learning table is ``benchmarks/traffic_learning.py``'s table of
    its committed result file (``--table-from``)."""
    import json

    from benchmarks.traffic_learning import table

    page = (ROOT / "docs/envs/traffic.md").read_text()
    for name in ("traffic-learning", "traffic-learning-unscaled"):
        block = page.split(f"<!-- {name} -->\n", 1)[1].split(f"<!-- /{name} -->", 1)[0]
        result = json.loads((ROOT / f"benchmarks/results/{name}.json").read_text())
        assert block.strip() == table(result)


# ---- the truncation section's prose --------------------------------------------------------
#: A number as written in text: digits with a decimal point (settings such as κ, B or seeds
#: are integers; measured values carry decimals).
DECIMAL = re.compile(r"(?<![\w.^])(\d+\.\d+)(?![\w.])")
#: Any number in a source (JSON or markdown), exponents included.
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def _decimals_in(text: str) -> list[str]:
    return DECIMAL.findall(text.replace("–", " ").replace("/", " "))


def _rounds_to(written: str, sources: str) -> bool:
    """Whether some number of ``sources``, rounded to as many decimals as ``written`` has,
    is ``written``."""
    places = len(written.split(".")[1])
    return any(format(abs(float(x)), f".{places}f") == written
               for x in NUMBER.findall(sources.replace(",", "")))


def test_rounds_to_finds_rounded_values_and_only_those() -> None:
    assert _rounds_to("0.34", "bias 0.344 and 7.9e-15")
    assert _rounds_to("0.0019", '{"bias": 0.00194}')
    assert not _rounds_to("0.35", "bias 0.344")
    assert _decimals_in("0.5, 0.34 (κ = 4), 0.30–0.47, 1.672 / 1.658, 2^31 and v0.1") == [
        "0.5", "0.34", "0.30", "0.47", "1.672", "1.658"]


def test_readme_truncation_prose_numbers_are_the_studies_numbers() -> None:
    """Every decimal number in the prose of the README's truncation section (outside the
    generated tables) is a number of the source its paragraph cites, as rounded: the
    truncation study's JSON, report and training table; docs/truncation.md's sampled-gradient
    table; the κ-at-finite-samples benchmark's JSON and tables (the contrast prior's too)."""
    import json

    from benchmarks.kappa_samples import table
    from netmorl.experiments.studies.truncation import training_summary

    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Truncation: does κ help?", 1)[1].split("\n## ", 1)[0]
    for name in ("truncation-training", "kappa-samples"):
        head, rest = section.split(f"<!-- {name} -->", 1)
        section = head + rest.split(f"<!-- /{name} -->", 1)[1]
    truncation_json = (ROOT / "docs/study/truncation/truncation.json").read_text()
    truncation = (truncation_json + (ROOT / "docs/study/truncation/report.md").read_text()
                  + training_summary(json.loads(truncation_json)))
    kappa_json = (ROOT / "benchmarks/results/kappa-samples.json").read_text()
    kappa = kappa_json + table(json.loads(kappa_json)["rows"])
    contrast = [r for name in ("kappa-samples-contrast-pairwise-t",
                               "kappa-samples-contrast-pairwise-t-k2")
                for r in json.loads((ROOT / f"benchmarks/results/{name}.json").read_text())["rows"]]
    kappa_which = table(json.loads(kappa_json)["rows"]) + table(contrast)
    sampled = (ROOT / "docs/truncation.md").read_text()
    from benchmarks.kappa_limit import table as limit_table
    limit_json = (ROOT / "benchmarks/results/kappa-limit.json").read_text()
    limits = limit_table(json.loads(limit_json)["rows"]) + kappa_which
    #: (words that open the paragraph, its source).
    sources = [("`netmorl reproduce truncation", truncation), ("The error any exact", truncation),
               ("`hashed-t` stores", sampled), ("The `local` critic", truncation),
               ("Sampled estimates", sampled), ("In training at", truncation),
               ("The rows with a critic shrink", truncation), ("**κ at finite", kappa),
               ("Gap differences", kappa_which), ("The exact limits", limits)]
    paragraphs = [p.strip().removeprefix("- ") for p in re.split(r"\n\s*\n|\n- ", section)]
    paragraphs = [p for p in paragraphs if p]
    checked = 0
    for paragraph in paragraphs:
        (source,) = [s for opening, s in sources if paragraph.startswith(opening)]
        for written in _decimals_in(paragraph):
            if written == "0.005" and paragraph.startswith("Gap differences"):
                continue  # the tie threshold: a choice, not a measurement
            assert _rounds_to(written, source), (written, paragraph[:60])
            checked += 1
    assert checked >= 30


# ---- the paper and scale studies' findings -------------------------------------------------
@pytest.mark.parametrize("study", ["paper", "scale"])
def test_readme_study_findings_are_generated_from_the_committed_summary(study: str) -> None:
    """The README's findings bullets of a study are what ``python -m
    netmorl.experiments.studies.findings docs/study/STUDY/summary.json`` prints."""
    import json

    from netmorl.experiments.studies.findings import findings

    summary = json.loads((ROOT / f"docs/study/{study}/summary.json").read_text())
    assert _readme_block(f"{study}-findings") == findings(summary)


@pytest.mark.parametrize("study", ["paper", "scale"])
def test_committed_summary_is_the_committed_reports_run(study: str) -> None:
    """The committed ``summary.json`` and ``report.md`` come from one run: each method's
    outcome row starts with its seed count and its seeds' mean ± std of every J, as the
    report formats them."""
    import json

    import numpy as np

    summary = json.loads((ROOT / f"docs/study/{study}/summary.json").read_text())
    report = (ROOT / f"docs/study/{study}/report.md").read_text()
    for network in summary["networks"]:
        section = report.split(f"`{network['network']}`", 1)[1].split("\n## ", 1)[0]
        for method in network["methods"]:
            J = np.asarray([s["J"] for s in method["seeds"]])
            cells = [f"{v[0]:.3f}" if len(v) == 1 else f"{v.mean():.3f} ± {v.std():.3f}"
                     for v in J.T]
            row = next(line for line in section.splitlines()
                       if line.startswith(f"| {method['label']} | "))
            values = [c.split(";")[0].strip() for c in row.strip("|").split("|")[1:]]
            assert values[: 1 + len(cells)] == [str(len(J)), *cells], row


def test_readme_momaland_numbers_are_the_reports() -> None:
    """Every decimal number of the README's MOMAland paragraph is one of the committed
    momaland report's (as rounded), bar the settings it names."""
    readme = (ROOT / "README.md").read_text()
    paragraph = readme.split("MOMAland's own benchmark side by side", 1)[1].split("\n\n", 1)[0]
    report = (ROOT / "docs/study/momaland/report.md").read_text()
    written = [w for w in _decimals_in(paragraph) if w not in ("-1.5", "1.5", "0.01")]
    assert len(written) >= 7
    for number in written:
        assert _rounds_to(number, report), number


def test_readme_neural_speed_numbers_are_the_benchmarks() -> None:
    """The README's neural-learner speed paragraph states the committed throughput run's
    rates at n = 100 and speed-ups over MOMAPPO at n = 8, as rounded there, and its verdicts."""
    import json

    import numpy as np

    readme = (ROOT / "README.md").read_text()
    paragraph = readme.split("**The neural learner.**", 1)[1].split("\n\n", 1)[0]
    paragraph = " ".join(paragraph.split())
    targets = json.loads((ROOT / "benchmarks/results/neural-throughput.json").read_text())[
        "targets"]

    def power(value: float) -> str:
        exponent = int(np.floor(np.log10(value)))
        return f"{value / 10 ** exponent:.2f}·10" + "⁰¹²³⁴⁵⁶⁷⁸⁹"[exponent]

    fast, default = targets["fast"], targets["default"]
    assert fast["speedup_vs_momappo_n8"]["met"] and fast["agent_steps_per_s_n100"]["met"]
    assert not (default["speedup_vs_momappo_n8"]["met"]
                or default["agent_steps_per_s_n100"]["met"])
    assert (f"makes {power(fast['agent_steps_per_s_n100']['value'])} agent-steps/s at n = 100 "
            f"and is {fast['speedup_vs_momappo_n8']['value']:.0f}× MOMAPPO") in paragraph
    assert (f"makes {power(default['agent_steps_per_s_n100']['value'])} and "
            f"{default['speedup_vs_momappo_n8']['value']:.1f}×, and meets neither") in paragraph


def test_readme_neural_check_numbers_are_the_docs_tables() -> None:
    """The README's sentence on the neural learner's exact check quotes docs/neural.md's
    check tables (generated from the committed JSON and tested in test_neural_options)."""
    readme = (ROOT / "README.md").read_text()
    paragraph = readme.split("Checked against that laboratory on robot paths", 1)[1].split(
        "\n\n", 1)[0]
    tables = (_page_block("docs/neural.md", "neural-exact-check")
              + _page_block("docs/neural.md", "neural-exact-check-regularisers"))
    written = [w for w in _decimals_in(paragraph) if w != "0.02"]  # the target
    assert len(written) == 2
    for number in written:
        assert f"+{number}" in tables, number
    # The seed counts the sentence gives beside each median, and its range over every κ.
    assert "| 5-5-5-3 | 1 | +0.0025 | 9/10 | 10/10 | +0.0043 |" in tables
    assert "| exact-check | 150 | +0.0019 | 18/20 | 20/20 |" in tables
    assert "18 of 20 seeds within" in paragraph
    import json

    from benchmarks.neural_exact_check import DEFAULT_JSON

    rows = [row for result in json.loads(DEFAULT_JSON.read_text())["networks"].values()
            for row in result["rows"] if row["algorithm"] == "neural"]
    assert {(row["runs"], row["better"]) for row in rows} == {(10, 10)}
    assert (min(r["within"] for r in rows), max(r["within"] for r in rows)) == (8, 10)
    assert "in 8 to 10 of 10 seeds" in " ".join(paragraph.split())


def test_readme_scale_study_feature_counts_are_the_maps() -> None:
    """The README's reason the scale study runs ``plain``: the weights per agent and
    objective of the two presets' κ = 1 maps on its largest network (n = 400)."""
    import netmorl
    from netmorl.algos import features, gtmoac
    from netmorl.experiments.studies.paper import scale_network

    env = netmorl.make("robot-paths-v0", network=scale_network(400), robots_per_start=2)
    sizes = [features.make_feature_map(env.spec, 1, cfg.features, cfg.step_features)
             .num_features for cfg in (gtmoac.PRESETS["default"], gtmoac.PRESETS["plain"])]
    readme = (ROOT / "README.md").read_text()
    assert (f"({sizes[0]:,} weights per agent and objective at n = 400, where `local` has "
            f"{sizes[1]})") in " ".join(readme.split())
