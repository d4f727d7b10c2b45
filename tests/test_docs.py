"""The docs check: README.md and the pages under docs/ stay true to the repository.

Pages: README.md, docs/*.md and every docs/**/README.md. For each page:

* every relative link and image names a file or folder that exists, and a link into a
  Markdown page with a ``#fragment`` names a heading of that page (GitHub's slugs); a
  link out of the repository (``../shared/DESIGN.md``) is checked where the folder it
  points into exists beside the checkout;
* every command shown, ``python -m jcbf.X ...`` or ``python experiments/X.py ...``, names
  a module or script that exists, a subcommand its parser has, and only flags its parser
  has. The parsers are built in-process (``build_parser()``, else ``main()`` stopped at
  its ``parse_args``), never run;
* every ``make TARGET`` shown names a target of the Makefile;
* every repository path shown in code (``jcbf/...``, ``tests/...``, ``experiments/...``,
  ``docs/...``) exists, a ``tests/x.py::name`` names a test of that file, and every dotted
  name ``jcbf.a.b`` imports (a module, or an attribute of one).

Code is what is in backticks, fenced blocks and indented lines; placeholders
(``<name>``, ``X``, ``NAME``) are not checked. The checker's functions take a page's text,
so the tests at the bottom plant broken links, flags and targets and see them reported.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import importlib.util
import inspect
import re
import sys
from pathlib import Path
from unittest import mock

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 300


def doc_pages(root: Path = ROOT) -> list[Path]:
    """README.md, docs/*.md and docs/**/README.md."""
    docs = root / "docs"
    pages = {root / "README.md", *docs.glob("*.md"), *docs.glob("**/README.md")}
    return sorted(p for p in pages if p.is_file())


# --- Markdown: code and prose ----------------------------------------------------------

FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,})")
INLINE_CODE = re.compile(r"(?<!`)(`+)(?!`)(.+?)(?<!`)\1(?!`)", re.S)


def split_markdown(text: str) -> tuple[str, list[str]]:
    """(prose, fenced blocks): the text with every fenced block blanked (line numbers
    kept), and the blocks' contents."""
    prose, blocks, block, fence = [], [], [], None
    for line in text.split("\n"):
        match = FENCE.match(line)
        if fence is None and match:
            fence, block = match.group(1)[0] * 3, []
            prose.append("")
        elif fence is not None and line.strip().startswith(fence):
            blocks.append("\n".join(block))
            fence = None
            prose.append("")
        elif fence is not None:
            block.append(line)
            prose.append("")
        else:
            prose.append(line)
    if fence is not None:  # an unclosed fence: Markdown runs it to the end
        blocks.append("\n".join(block))
    return "\n".join(prose), blocks


def _blank(match: re.Match) -> str:
    return re.sub(r"[^\n]", " ", match.group(0))


def inline_spans(prose: str) -> list[str]:
    """The inline code spans of `prose` (no span crosses a blank line)."""
    return [m.group(2) for m in INLINE_CODE.finditer(prose) if "\n\n" not in m.group(2)]


def without_spans(prose: str) -> str:
    return INLINE_CODE.sub(lambda m: m.group(0) if "\n\n" in m.group(2) else _blank(m), prose)


def code_texts(text: str) -> list[str]:
    """Every piece of code of a page, backslash continuations joined: fenced blocks,
    inline spans, and indented code (lines of 4 spaces or more after a blank line)."""
    prose, blocks = split_markdown(text)
    texts = [*blocks, *(" ".join(span.split("\n")) for span in inline_spans(prose))]
    previous_blank, in_block = True, False
    for line in without_spans(prose).split("\n"):
        in_block = line.startswith("    ") and bool(line.strip()) and (previous_blank
                                                                      or in_block)
        if in_block:
            texts.append(line)
        previous_blank = not line.strip()
    texts = [re.sub(r"\\\n\s*", " ", t) for t in texts]
    # An indented block's lines come one by one: join a line ending in a backslash to
    # the next.
    joined: list[str] = []
    for t in texts:
        if joined and joined[-1].endswith("\\"):
            joined[-1] = joined[-1][:-1] + " " + t.strip()
        else:
            joined.append(t)
    return joined


# --- links ------------------------------------------------------------------------------

LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$", re.M)
HTML_LINK = re.compile(r"<(?:img|a|source|video)\b[^>]*?\b(?:src|href)=\"([^\"]+)\"", re.I)
SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")
HEADING = re.compile(r"^ {0,3}#{1,6}\s+(.*?)\s*#*\s*$", re.M)
HTML_ANCHOR = re.compile(r"<a\b[^>]*\b(?:name|id)=\"([^\"]+)\"", re.I)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped (``-`` and ``_``
    kept), spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link keeps its text
    text = re.sub(r"<[^>]+>", "", text).strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(text: str) -> set[str]:
    """The fragments a page answers to: its headings' slugs (a repeated one gets -1,
    -2, ...) and its HTML anchors."""
    prose, _ = split_markdown(text)
    seen: dict[str, int] = {}
    found = set(HTML_ANCHOR.findall(prose))
    for heading in HEADING.findall(prose):
        base = slug(heading)
        count = seen.get(base, 0)
        seen[base] = count + 1
        found.add(base if count == 0 else f"{base}-{count}")
    return found


def links(text: str) -> list[tuple[int, str]]:
    """(line, target) of every link and image of a page, outside code."""
    prose, _ = split_markdown(text)
    plain = without_spans(prose)
    found = []
    for pattern in (LINK, REFERENCE, HTML_LINK):
        for m in pattern.finditer(plain):
            found.append((plain.count("\n", 0, m.start()) + 1, m.group(1)))
    return sorted(found)


def check_links(page: Path, text: str | None = None, root: Path = ROOT) -> list[str]:
    """Problems with the links and images of `page`: targets that do not exist, and
    fragments that are not a heading of the Markdown page they point into."""
    text = page.read_text(encoding="utf-8") if text is None else text
    name = _name(page, root)
    problems = []
    for line, target in links(text):
        if SCHEME.match(target) or target.startswith("//"):
            continue  # http:, https:, mailto:: not a file of the repository
        path, _, fragment = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page.resolve()
        where = f"{name}:{line}: {target}"
        top = root.resolve()
        if not resolved.is_relative_to(top):
            if not resolved.is_relative_to(top.parent):
                problems.append(f"{where}: leaves the repository and the folder beside it")
                continue
            if not (top.parent / resolved.relative_to(top.parent).parts[0]).exists():
                continue  # into a folder beside the checkout that this machine lacks
        if not resolved.exists():
            problems.append(f"{where}: {path} does not exist")
            continue
        if fragment and resolved.suffix == ".md":
            page_text = text if resolved == page.resolve() else resolved.read_text("utf-8")
            if fragment not in anchors(page_text):
                problems.append(f"{where}: no heading #{fragment} in {path or name}")
    return problems


def _name(page: Path, root: Path) -> str:
    try:
        return str(page.resolve().relative_to(root.resolve()))
    except ValueError:
        return str(page)


# --- commands ---------------------------------------------------------------------------

COMMAND = re.compile(r"(?<![\w/.-])(?:[\w./]*/)?python3?\s+"
                     r"(?:-m\s+(?P<module>jcbf(?:\.\w+)+)|(?P<script>experiments/[^\s`'\"]+?\.py))"
                     r"(?![\w.])")
# Where a shown command ends: a shell comment, a command separator, a pipe, a redirection.
COMMAND_END = re.compile(r"\s#|;|&&|\|\||\s\|\s|\s[<>]|\s2>|$", re.M)
FLAG = re.compile(r"(?<![\w-])--[A-Za-z][\w-]*")
PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_]*$")


class _Captured(BaseException):
    """Raised by a patched ``parse_args`` to hand back the parser a ``main()`` built."""

    def __init__(self, parser: argparse.ArgumentParser):
        super().__init__()
        self.parser = parser


def parser_of(module) -> argparse.ArgumentParser:
    """The argparse parser of a CLI module: its ``build_parser()``, else the parser its
    ``main()`` builds, taken at the ``parse_args`` call (nothing runs)."""
    build = getattr(module, "build_parser", None)
    if callable(build):
        return build()
    main = getattr(module, "main", None)
    if not callable(main):
        raise LookupError(f"{module.__name__} has neither build_parser() nor main()")

    def capture(self, *args, **kwargs):
        raise _Captured(self)

    with (mock.patch.object(argparse.ArgumentParser, "parse_args", capture),
          mock.patch.object(argparse.ArgumentParser, "parse_known_args", capture)):
        try:
            main([]) if inspect.signature(main).parameters else main()
        except _Captured as captured:
            return captured.parser
    raise LookupError(f"{module.__name__}.main() returned without parsing its arguments")


@functools.cache
def module_cli(module: str) -> argparse.ArgumentParser:
    """The parser behind ``python -m <module>``; LookupError when there is none."""
    try:
        spec = importlib.util.find_spec(module)
    except ModuleNotFoundError:
        spec = None
    if spec is None:
        raise LookupError(f"no module {module}")
    target = module
    if spec.submodule_search_locations is not None:  # a package: python -m runs __main__
        main_spec = importlib.util.find_spec(f"{module}.__main__")
        if main_spec is None:
            raise LookupError(f"{module} has no __main__.py")
        shim = Path(main_spec.origin).read_text(encoding="utf-8")
        delegate = re.search(r"^from\s+([\w.]+)\s+import\s+main\b", shim, re.M)
        if delegate is None:
            raise LookupError(f"{module}/__main__.py does not import a main() to read")
        target = delegate.group(1)
    return parser_of(importlib.import_module(target))


@functools.cache
def script_cli(script: str, root: Path = ROOT) -> argparse.ArgumentParser:
    """The parser of ``python experiments/X.py``; LookupError when the file is missing."""
    path = root / script
    if not path.is_file():
        raise LookupError(f"no script {script}")
    name = "_docs_" + re.sub(r"\W", "_", script.removesuffix(".py"))
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look their module up
    spec.loader.exec_module(module)
    return parser_of(module)


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return set(parser._option_string_actions)


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _expand_braces(text: str) -> list[str]:
    match = re.search(r"\{([^{}]*,[^{}]*)\}", text)
    if match is None:
        return [text]
    return [expanded for choice in match.group(1).split(",")
            for expanded in _expand_braces(text[:match.start()] + choice + text[match.end():])]


def commands(code: str) -> list[tuple[str, str, str]]:
    """(kind, name, arguments) of every command in a piece of code: kind "module" or
    "script"; the arguments run to the end of the command (comment, separator, pipe,
    redirection, or the next command)."""
    found = []
    matches = list(COMMAND.finditer(code))
    for i, m in enumerate(matches):
        stop = matches[i + 1].start() if i + 1 < len(matches) else len(code)
        rest = code[m.end():stop]
        end = COMMAND_END.search(rest)
        rest = rest[:end.start()] if end else rest
        if m.group("module"):
            found.append(("module", m.group("module"), rest))
        else:
            found += [("script", s, rest) for s in _expand_braces(m.group("script"))]
    return found


def check_command(kind: str, name: str, rest: str, root: Path = ROOT) -> list[str]:
    """Problems with one shown command: a missing module or script, an unknown
    subcommand, a flag its parser does not have."""
    shown = f"python {'-m ' if kind == 'module' else ''}{name}"
    if kind == "module" and any(PLACEHOLDER.match(part) for part in name.split(".")[1:]):
        return []
    if kind == "script" and re.search(r"[<*\[]|/[A-Z]+\.py$", name):
        return []
    try:
        parser = module_cli(name) if kind == "module" else script_cli(name, root)
    except LookupError as err:
        return [f"`{shown}`: {err}"]
    allowed = _options(parser)
    subs = _subparsers(parser)
    tokens = rest.split()
    if subs and tokens and not tokens[0].startswith(("-", "[", "(", ".")):
        names = [t.strip("[](){}`'\",:;.") for t in re.split(r"\\?\|", tokens[0])]
        names = [n for n in names if n and not PLACEHOLDER.match(n)]
        unknown = [n for n in names if n not in subs]
        if unknown:
            return [f"`{shown} {tokens[0]}`: no subcommand {', '.join(unknown)} "
                    f"(it has {', '.join(subs)})"]
        for n in names or subs:  # a placeholder (NAME) may be any subcommand
            allowed |= _options(subs[n])
    elif subs:
        for sub in subs.values():
            allowed |= _options(sub)
    missing = sorted({flag for flag in FLAG.findall(rest) if flag not in allowed})
    return [f"`{shown}`: no flag {flag}" for flag in missing]


def check_commands(page: Path, text: str | None = None, root: Path = ROOT) -> list[str]:
    text = page.read_text(encoding="utf-8") if text is None else text
    problems = []
    for code in code_texts(text):
        for kind, name, rest in commands(code):
            problems += [f"{_name(page, root)}: {p}" for p in check_command(kind, name, rest,
                                                                              root)]
    return problems


# --- make targets -----------------------------------------------------------------------

MAKE = re.compile(r"(?<![\w$(./-])make((?:\s+[A-Z_]+=\S*)*)\s+([a-z][\w-]*)")
TARGET = re.compile(r"^([A-Za-z0-9][\w.-]*(?:\s+[A-Za-z0-9][\w.-]*)*)\s*:(?!=)", re.M)


def make_targets(root: Path = ROOT) -> set[str]:
    text = (root / "Makefile").read_text(encoding="utf-8")
    return {t for m in TARGET.finditer(text) for t in m.group(1).split()}


def check_make(page: Path, text: str | None = None, root: Path = ROOT) -> list[str]:
    text = page.read_text(encoding="utf-8") if text is None else text
    targets = make_targets(root)
    return [f"{_name(page, root)}: `make {m.group(2)}`: no such target in the Makefile"
            for code in code_texts(text) for m in MAKE.finditer(code)
            if m.group(2) not in targets]


# --- paths and dotted names -------------------------------------------------------------

PATH = re.compile(r"(?<![\w./-])((?:jcbf|tests|experiments|docs)/[\w./-]*)(::\w+)?")
PATH_PLACEHOLDER = re.compile(r"^[A-Z]{1,4}$")
DOTTED = re.compile(r"(?<![\w./-])(jcbf(?:\.\w+)+)(?![\w/-])")


@functools.cache
def resolves(dotted: str) -> str | None:
    """None when `dotted` imports (a module, or attributes of one); else why not."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        name = ".".join(parts[:cut])
        try:
            if importlib.util.find_spec(name) is None:
                continue
        except ModuleNotFoundError:
            continue
        obj = importlib.import_module(name)
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return f"{name} has no {'.'.join(parts[cut:])}"
            obj = getattr(obj, attr)
        return None
    return "no such module"


def check_paths(page: Path, text: str | None = None, root: Path = ROOT) -> list[str]:
    """Problems with the repository paths and dotted jcbf names shown in code."""
    text = page.read_text(encoding="utf-8") if text is None else text
    name = _name(page, root)
    problems = []
    for code in code_texts(text):
        for m in PATH.finditer(code):
            path, test = m.group(1).rstrip("."), m.group(2)
            after = code[m.end():m.end() + 1]
            if after in "<{*" and after:
                continue  # a placeholder: docs/scenarios/<name>.png
            if any(PATH_PLACEHOLDER.match(Path(part).stem) for part in Path(path).parts):
                continue  # jcbf/X/__main__.py
            if not (root / path).exists():
                problems.append(f"{name}: `{path}` does not exist")
                continue
            if test and not re.search(rf"^\s*def {test[2:]}\b", (root / path).read_text(
                    encoding="utf-8"), re.M):
                problems.append(f"{name}: `{path}{test}`: no such test")
        for m in DOTTED.finditer(code):
            dotted = m.group(1)
            if any(PLACEHOLDER.match(p) for p in dotted.split(".")[1:]):
                continue
            why = resolves(dotted)
            if why:
                problems.append(f"{name}: `{dotted}`: {why}")
    return problems


# --- the checks -------------------------------------------------------------------------

PAGES = doc_pages()


def _report(problems: list[str]) -> str:
    return f"{len(problems)} problem(s) in the docs:\n" + "\n".join(problems)


def test_pages_are_found():
    names = {_name(p, ROOT) for p in PAGES}
    assert "README.md" in names and any(n.startswith("docs/") for n in names)


def test_readme_fits_on_a_few_screens():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (at most {README_MAX_LINES})"


def test_every_link_and_image_exists():
    problems = [p for page in PAGES for p in check_links(page)]
    assert not problems, _report(problems)


def test_every_command_shown_parses():
    problems = [p for page in PAGES for p in check_commands(page)]
    assert not problems, _report(problems)


def test_every_make_target_named_exists():
    problems = [p for page in PAGES for p in check_make(page)]
    assert not problems, _report(problems)


def test_every_path_and_name_shown_exists():
    problems = [p for page in PAGES for p in check_paths(page)]
    assert not problems, _report(problems)


# --- the checker catches what it should (planted mistakes) ------------------------------

def _planted(tmp_path: Path, text: str) -> Path:
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "real.md").write_text("# Real page\n\n## A section\n")
    (tmp_path / "fig.png").write_bytes(b"")
    page = tmp_path / "README.md"
    page.write_text(text, encoding="utf-8")
    return page


def test_checker_reports_a_broken_link(tmp_path):
    page = _planted(tmp_path, "\n".join([
        "# Title",
        "[fine](docs/real.md), [fine too](docs/real.md#a-section), ![ok](fig.png),",
        "[broken](docs/missing.md) and ![gone](docs/figures/none.gif)",
        "[bad fragment](docs/real.md#no-such-section), [here](#title), [web](https://x.org)",
        "`[not a link](in/code.md)`",
        "```",
        "[nor this](in/a/block.md)",
        "```",
        "<img src=\"docs/no.png\">",
    ]))
    problems = check_links(page, root=tmp_path)
    assert len(problems) == 4, problems
    assert "README.md:3: docs/missing.md: docs/missing.md does not exist" in problems
    assert any("docs/figures/none.gif does not exist" in p for p in problems)
    assert any("no heading #no-such-section" in p for p in problems)
    assert any("docs/no.png does not exist" in p for p in problems)
    # A page under docs/ resolves its links from its own folder.
    sub = tmp_path / "docs" / "topic.md"
    sub.write_text("[up](../fig.png) [same](real.md) [wrong](docs/real.md)\n")
    assert [p.split(": ", 2)[-1] for p in check_links(sub, root=tmp_path)] == [
        "docs/real.md does not exist"]


def test_checker_reports_unknown_flags_subcommands_and_scripts(tmp_path):
    page = _planted(tmp_path, "\n".join([
        "`python -m jcbf.sweep --scenario poc --no-such-flag 3 --out d`",
        "`python -m jcbf.bench scale --agents 16` and `python -m jcbf.bench nope`",
        "`python -m jcbf.nothing_here --x`, `python experiments/missing.py`",
        "```",
        "python -m jcbf.rollout --scenario poc --zeta 1 --eta 1 --out r.npz  # --not-a-flag",
        "python -m jcbf.plot r.npz \\",
        "    --animate a.gif --strid 3",
        "```",
    ]))
    problems = check_commands(page, root=ROOT)
    assert any("jcbf.sweep`: no flag --no-such-flag" in p for p in problems), problems
    assert any("no subcommand nope" in p for p in problems), problems
    assert any("no module jcbf.nothing_here" in p for p in problems), problems
    assert any("no flag --strid" in p for p in problems), problems
    assert not any("--not-a-flag" in p or "--agents" in p for p in problems), problems
    assert any("experiments/missing.py" in p for p in check_commands(page, root=tmp_path))


def test_checker_reports_missing_make_targets_and_paths(tmp_path):
    (tmp_path / "Makefile").write_text("PY := x\n.PHONY: test\ntest: $(PY)\n\tpytest\n")
    page = _planted(tmp_path, "`make test`, `make nonsense`, `RUN_DIR=r make test`\n"
                              "`docs/real.md`, `docs/gone.md`, `docs/scenarios/<name>.png`\n")
    assert check_make(page, root=tmp_path) == [
        "README.md: `make nonsense`: no such target in the Makefile"]
    assert check_paths(page, root=tmp_path) == ["README.md: `docs/gone.md` does not exist"]
    assert resolves("jcbf.model.cbf_params.CBFParams") is None
    assert resolves("jcbf.model.no_such_thing") is not None


@pytest.mark.parametrize("heading, anchor", [
    ("Training the online CBF (PPO)", "training-the-online-cbf-ppo"),
    ("Scale: 1,024 agents at O(N K)", "scale-1024-agents-at-on-k"),
    ("`python -m jcbf.bench scale` (measured)", "python--m-jcbfbench-scale-measured"),
    ("Why agents fail (issue 25)", "why-agents-fail-issue-25"),
])
def test_slug_is_githubs(heading, anchor):
    assert slug(heading) == anchor
