"""The docs say what the committed files say.

- Every generated table of scores (README.md, docs/*.md, baselines/INTRO.md) is what ``baselines/headline.py``
  makes of the committed scorecards, and baselines/README.md is INTRO.md with the cards.
- The README's claims (the shipped policies' numbers, which is best, which are within noise of it, what
  ``python train.py`` makes), read back from its text, hold against the scorecards (JSON), computed here
  without the generator; docs/training.md, baselines/INTRO.md and the Makefile name the same best policy.
- What ``make demo`` does is said the same way in the README, the Makefile, docs/training.md and
  recipes/demo.toml, and is what the Makefile and the recipe do.
- Every block of docs/benchmarks.md written by a benchmark is the formatting (``benchmarks/tables.py``) of its
  committed results file ``benchmarks/results/NAME.json``.
- Every relative link and image of the markdown files resolves, anchors included, and every figure names the
  command that makes it.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from nullspace_formation.tools.scoring import load_suite, paired_bootstrap_ci, verdict

ROOT = Path(__file__).resolve().parents[1]
BASELINES = ROOT / "baselines"


def _module(path: Path):
    """A script of the repository as a module (its folder on sys.path, as when it runs)."""
    sys.path.insert(0, str(path.parent))
    try:
        spec = importlib.util.spec_from_file_location(f"_doc_claims_{path.stem}", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(path.parent))


@pytest.fixture(scope="module")
def headline():
    return _module(BASELINES / "headline.py")


def _card(suite: str, name: str) -> dict:
    return json.loads((BASELINES / suite / f"{name}.json").read_text())


def _text(path: Path) -> str:
    """A file's text with its line breaks (and a Makefile's comment marks) folded into spaces."""
    text = path.read_text()
    if path.name == "Makefile" or path.suffix == ".toml":
        text = re.sub(r"\n#\s*", " ", text)
    return re.sub(r"\s+", " ", text)


# ---------------------------------------------------------------------------------------------------------
# generated tables of scores
# ---------------------------------------------------------------------------------------------------------
def test_every_table_of_scores_is_generated_from_the_scorecards(headline):
    blocks = 0
    stale = []
    for path in headline.files():
        text = path.read_text()
        blocks += len(headline.MARK.findall(text))
        if headline.render(text) != text:
            stale.append(str(path.relative_to(ROOT)))
    assert not stale, f"stale tables of scores in {stale}: run python baselines/headline.py --write"
    assert blocks >= 20
    for path in (ROOT / "README.md", ROOT / "docs" / "training.md", BASELINES / "INTRO.md"):
        assert "<!-- scores: best -->" in path.read_text(), f"{path.name} does not say which policy is best"
    make_scorecards = _module(BASELINES / "make_scorecards.py")
    assert (BASELINES / "README.md").read_text() == make_scorecards.index_text(), (
        "baselines/README.md is not INTRO.md and the cards: run python baselines/headline.py --write")


def test_a_table_that_drifts_from_its_card_is_found(headline):
    """The check above can fail: a number changed by hand, or a card changed, no longer renders the same."""
    text = (ROOT / "README.md").read_text()
    block = headline.MARK.search(text[text.index("<!-- scores: shipped -->"):])[0]
    edited = block.replace("| 0.22 |", "| 0.20 |", 1)
    assert edited != block and headline.render(edited) != edited
    card = json.loads((BASELINES / "realistic" / "choice_search_realistic.json").read_text())
    card["summary"]["collided"]["policy"] = 0.30
    original = headline.load_card
    headline.load_card = lambda s, n: card if (s, n) == ("realistic", "choice_search_realistic") else original(s, n)
    try:
        assert headline.render(block) != block
    finally:
        headline.load_card = original


def test_a_block_the_generator_does_not_know_is_an_error(headline):
    with pytest.raises(ValueError, match="not a block"):
        headline.render("<!-- scores: nonsense -->\n<!-- scores: end -->")
    with pytest.raises(FileNotFoundError, match="no such scorecard"):
        headline.render("<!-- scores: card realistic/no_such_policy -->\n<!-- scores: end -->")


# ---------------------------------------------------------------------------------------------------------
# the README's claims against the cards (computed here, not by the generator)
# ---------------------------------------------------------------------------------------------------------
NOT_LEARNED = {"baseline", "baseline_plus", "zero", "random"}


def _shipped_cards(suite: str = "realistic") -> dict[str, dict]:
    """The learned policies' cards of ``suite``'s default episodes against the paper's controller."""
    n = load_suite(suite).episodes
    out = {}
    for p in sorted((BASELINES / suite).glob("*.json")):
        c = json.loads(p.read_text())
        if p.stem in NOT_LEARNED or p.stem.startswith("planner") or c["seeds"][1] != n:
            continue
        if c.get("against", "baseline") == "baseline":
            out[p.stem] = c
    return out


def _cost(c: dict) -> float:
    return c["summary"]["primary_cost"]["policy"]


def _ties(best: dict, cards: dict[str, dict]) -> set[str]:
    tied = set()
    for name, c in cards.items():
        if c is best:
            continue
        d = np.array([a["primary_cost"] - b["primary_cost"] for a, b in zip(c["policy_episodes"], best["policy_episodes"], strict=True)])
        if verdict(*paired_bootstrap_ci(d, seed=c["seeds"][0]), False) == "indistinguishable":
            tied.add(name)
    return tied


def _said(text: str, claim: str) -> str:
    m = re.search(r"\*\*" + re.escape(claim) + r"\*\*: `(\w+)`", text)
    assert m, f"no '**{claim}**: `NAME`' claim"
    return m[1]


def test_the_readme_names_the_best_policy_of_the_scorecards():
    cards = _shipped_cards()
    assert len(cards) >= 6
    ranked = sorted(cards, key=lambda n: _cost(cards[n]))
    best = ranked[0]
    alone = next(n for n in ranked if "_search_" not in n)
    readme = _text(ROOT / "README.md")
    assert _said(readme, "Best shipped policy") == best
    assert _said(readme, "Best without a search") == alone
    within = re.search(r"\*\*Within noise of it\*\* \([^)]*\): (.*?)\.", readme)[1]
    assert set(re.findall(r"`(\w+)`", within)) == _ties(cards[best], cards)
    # the same best policy wherever the docs say which is best
    for path in (ROOT / "docs" / "training.md", BASELINES / "INTRO.md"):
        assert _said(_text(path), "Best shipped policy") == best, path
    makefile = re.search(r"the best shipped policy is (\w+)", _text(ROOT / "Makefile"))
    assert makefile and makefile[1] == best, "the Makefile's demo comment names another best policy"


def test_the_readme_numbers_are_the_scorecards():
    readme = (ROOT / "README.md").read_text()
    rows = re.findall(r"^\| `(\w+)` \| [^|]* \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|$", readme, re.M)
    assert len(rows) >= 8
    names = [r[0] for r in rows]
    assert {"baseline", "baseline_plus", "choice_ppo_realistic"} <= set(names)
    for name, *cells in rows:
        side = "baseline" if name == "baseline" else "policy"
        card = name if name != "baseline" else "baseline_plus"  # every card carries the paper controller's episodes
        real, std = _card("realistic", card)["summary"], _card("standard", card)["summary"]
        want = (f"{real['collided'][side]:.2f}", f"{real['success'][side]:.2f}", f"{real['primary_cost'][side]:.1f}",
                f"{std['collided'][side]:.2f}", f"{std['success'][side]:.2f}")  # fmt: skip
        assert tuple(cells) == want, f"README's row of {name}: {cells}, the cards: {want}"
    learned = [n for n in names if n not in NOT_LEARNED]
    assert learned == sorted(learned, key=lambda n: _cost(_card("realistic", n))), "README's table is not best first"
    claims = re.findall(r"`(\w+)`(?: \([^)]*\)|, rank \d+ of \d+|\))[:,] collisions (\d+\.\d+) and success (\d+\.\d+)", readme)
    assert len(claims) >= 4, claims
    for name, collisions, success in claims:
        s = _card("realistic", name)["summary"]
        assert (collisions, success) == (f"{s['collided']['policy']:.2f}", f"{s['success']['policy']:.2f}"), name


def test_train_py_makes_the_policy_the_docs_say_it_makes():
    """``python train.py`` with no flags is the command of baselines/choice_ppo_realistic/ with its
    ``--timesteps`` at the default (baselines/INTRO.md says so), and the README names that card."""
    from nullspace_formation.tools.training import TrainConfig

    readme = _text(ROOT / "README.md")
    assert re.search(r"\*\*What `python train.py` makes\*\*: `choice_ppo_realistic`", readme)
    saved = json.loads((BASELINES / "choice_ppo_realistic" / "choice_ppo_realistic.json").read_text())["config"]
    default = dataclasses.asdict(TrainConfig())
    differ = {k for k, v in saved.items() if (list(v) if isinstance(v, (list, tuple)) else v)
              != (list(default[k]) if isinstance(default[k], (list, tuple)) else default[k])}  # fmt: skip
    assert differ == {"timesteps", "out"}, differ
    intro = _text(BASELINES / "INTRO.md")
    assert f"`python train.py` with no flags is this command with `--timesteps {default['timesteps']}`" in intro
    assert f"--timesteps {saved['timesteps']} " in intro


# ---------------------------------------------------------------------------------------------------------
# make demo
# ---------------------------------------------------------------------------------------------------------
def _count(word: str) -> int:
    return {"one": 1, "two": 2, "three": 3}.get(word) or int(word.replace(",", ""))


def test_what_make_demo_does_is_said_the_same_everywhere():
    from nullspace_formation.scenarios.scenario import tomllib
    from nullspace_formation.tools.training import TrainConfig

    recipe = tomllib.loads((ROOT / "recipes" / "demo.toml").read_text())
    cfg = dataclasses.replace(TrainConfig(), **recipe)
    assert cfg.action_mode == "choice" and cfg.init_from == "planner", "make demo no longer trains the choice recipe"
    make = (ROOT / "Makefile").read_text()
    target = re.search(r"^demo:.*?\n((?:\t.*\n)+)", make, re.M)[1]
    assert "nsf reproduce all" in target
    assert "train.py --config recipes/demo.toml --out $(DEMO_TRAIN)" in target
    assert len(re.findall(r"nsf score --policy \$\(DEMO_TRAIN\)/best_model.zip", target)) == 3
    budget = re.compile(r"([\d,]+) teacher episodes, (one|\d+) DAgger rounds? of (\d+), ([\d,]+) PPO steps")
    for path in (ROOT / "Makefile", ROOT / "README.md", ROOT / "docs" / "training.md", ROOT / "recipes" / "demo.toml",
                 ROOT / "research" / "NOTES.md"):  # fmt: skip
        said = budget.findall(_text(path))
        assert said, f"{path.name} does not say make demo's budget"
        for teacher, rounds, per_round, steps in said:
            got = (_count(teacher), _count(rounds), _count(per_round), _count(steps))
            want = (cfg.teacher_episodes, cfg.dagger_rounds, cfg.dagger_episodes, cfg.timesteps)
            assert got == want, f"{path.name} says make demo's budget is {got}; recipes/demo.toml: {want}"
    readme_line = next(line for line in (ROOT / "README.md").read_text().splitlines() if line.startswith("make demo"))
    assert "reproduces the paper" in readme_line and "choice recipe" in readme_line


# ---------------------------------------------------------------------------------------------------------
# benchmarks
# ---------------------------------------------------------------------------------------------------------
def test_the_benchmark_blocks_are_their_results_files():
    tables = _module(ROOT / "benchmarks" / "tables.py")
    page = (ROOT / "docs" / "benchmarks.md").read_text()
    for name, (begin, end) in tables.MARKERS.items():
        assert page.count(begin) == 1 and page.count(end) == 1, f"docs/benchmarks.md: the {name} markers"
        data = tables.load(name)
        assert tables.block(name, data) in page, (
            f"docs/benchmarks.md's {name} block is not benchmarks/results/{name}.json: rerun its benchmark")
        if "rows" in data:  # and it can fail: a number changed in the results is a different block
            first = data["rows"][0]
            key = next(k for k, v in first.items() if isinstance(v, float) or (isinstance(v, dict) and "median" in v))
            if isinstance(first[key], dict):
                first[key]["median"] *= 2
            else:
                first[key] *= 2
            assert tables.block(name, data) not in page


# ---------------------------------------------------------------------------------------------------------
# links and figures
# ---------------------------------------------------------------------------------------------------------
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _markdown_files() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted(BASELINES.glob("*.md")), *sorted((ROOT / "research").glob("*.md"))]  # fmt: skip
    return [f for f in files if f.exists()]


def _anchors(path: Path) -> set[str]:
    """GitHub's anchors of a markdown file's headings."""
    out, seen = set(), {}
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    for head in re.findall(r"^#{1,6} (.+?)\s*$", text, re.M):
        slug = re.sub(r"[^\w\- ]", "", head.lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_every_relative_link_resolves():
    bad = []
    for path in _markdown_files():
        text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
        for target in LINK.findall(text):
            if re.match(r"[a-z]+:", target):
                continue
            file, _, anchor = target.partition("#")
            dest = (path.parent / file).resolve() if file else path
            if not dest.exists():
                bad.append(f"{path.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                bad.append(f"{path.relative_to(ROOT)}: {target} (no such heading)")
    assert not bad, "\n".join(bad)


def test_the_link_check_sees_a_broken_link(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# A heading\n\n[ok](#a-heading) [no](#another)\n")
    assert _anchors(page) == {"a-heading"}
    assert LINK.findall(page.read_text()) == ["#a-heading", "#another"]


def test_every_figure_names_the_command_that_makes_it():
    """An image of the README or docs/ has a command (``python ...``, ``nsf ...``) in the three lines after
    it or earlier in its section."""
    missing = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        lines = path.read_text().splitlines()
        for i, line in enumerate(lines):
            if not line.startswith("!["):
                continue
            start = max((j for j in range(i) if lines[j].startswith("#")), default=0)
            near = "\n".join(lines[start:i] + lines[i + 1:i + 4])
            if not re.search(r"`(\.venv/bin/)?(python [\w/]+\.py|nsf \w+)[^`]*`", near):
                missing.append(f"{path.relative_to(ROOT)}:{i + 1}")
    assert not missing, f"figures without the command that makes them: {missing}"
