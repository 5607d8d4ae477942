"""The documentation: the site builds strictly, and every code block in README.md and docs/ runs.

The convention for fenced code blocks (README.md and docs/**/*.md):

- ```python blocks run: all of a page's, in order, in one fresh process of this environment, in
  an empty temporary folder (the process is forked from one that has imported the heavy
  third-party dependencies once, ``tests/docs_runner.py``: no project module, nothing of another
  page);
- ```bash blocks run each as its own ``bash -euo pipefail`` (side by side with the rest) in a
  temporary folder of its own where ``configs`` and ``agents`` link to the repository's, with
  this environment's ``bin`` first on ``PATH``;
- every block runs with ``METIS_EVAL_CACHE`` in another temporary folder, the page's;
- ```toml blocks must parse (``tomllib``);
- ```text blocks are shown output, never run;
- a block whose opening fence directly follows a line ``<!-- not run: REASON -->`` is skipped
  (the reason is required: how long it takes, what it needs, which test runs the same);
- any other language, or a block without one, fails naming the file and the line.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest
from markdown_it import MarkdownIt

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
BIN = Path(sys.executable).parent  # this environment's bin (the venv's, as `make test` runs it)
RUN = {"python", "bash"}
CHECKED = {"toml"}
SHOWN = {"text"}
NOT_RUN = re.compile(r"^<!--\s*not run:(.*)-->$")
ADMONITION = re.compile(r"^(\s*)(?:!!!|\?\?\?\+?)\s")  # admonition and details containers
FORBIDDEN = ("this VM", "../shared", "DESIGN.md", "NAVSIM_SCORING.md", "METIS_MODEL.md")
README_MAX_LINES = 300
BLOCK_TIMEOUT_S = 300
JOBS = len(os.sched_getaffinity(0))  # pages whose python blocks run side by side: as many as the cores
# imported once by the runner of the python blocks, before it forks a process per page: the slow
# imports of the harness's dependencies that the pages' blocks make (seconds each time), never a
# project module. Not torch: no page imports it (the harness imports it only for a model agent).
PRELOAD = ("scipy.signal", "scipy.stats", "highway_env", "gymnasium", "pandas", "shapely", "PIL.Image")


@dataclass(frozen=True)
class Block:
    """One fenced code block: where it starts (1-based line of its opening fence) and what it is."""

    line: int
    lang: str
    code: str
    skip_reason: str | None  # None: no "not run" marker


def _unwrap_containers(text: str) -> str:
    """Dedent admonition and details bodies, so fences inside them parse as fences.

    ``!!! note`` and ``??? note`` hold their content indented by four spaces, which CommonMark
    would read as an indented code block. The marker line becomes blank and the body moves left
    by four spaces, every line staying where it was (line numbers remain the file's); a nested
    container, now at the outer level, is unwrapped when the scan reaches it.
    """
    lines = text.split("\n")
    for i in range(len(lines)):
        match = ADMONITION.match(lines[i])
        if not match:
            continue
        indent = match.group(1)
        body = indent + "    "
        lines[i] = ""
        j = i + 1
        while j < len(lines) and (lines[j].startswith(body) or not lines[j].strip()):
            lines[j] = indent + lines[j][len(body) :] if lines[j].strip() else ""
            j += 1
    return "\n".join(lines)


def code_blocks(text: str, name: str) -> tuple[list[Block], list[str]]:
    """Every code block of a markdown text, and what breaks the convention (``name:line: why``)."""
    source = text.split("\n")
    blocks, problems = [], []
    for token in MarkdownIt("commonmark").parse(_unwrap_containers(text)):
        if token.type not in ("fence", "code_block") or token.map is None:
            continue
        line = token.map[0] + 1
        if token.type == "code_block":
            problems.append(f"{name}:{line}: an indented code block has no language; use a fence (```bash, ...)")
            continue
        lang = token.info.strip().split()[0].lower() if token.info.strip() else ""
        before = source[token.map[0] - 1].strip() if token.map[0] > 0 else ""
        skip = None
        marker = NOT_RUN.match(before)
        if marker:
            skip = marker.group(1).strip()
            if not skip:
                problems.append(f"{name}:{line}: '<!-- not run: REASON -->' needs a reason")
        elif before.startswith("<!--") and "not run" in before:
            problems.append(f"{name}:{line}: malformed marker {before!r}; expected '<!-- not run: REASON -->'")
        if not lang:
            problems.append(f"{name}:{line}: a code block without a language; expected one of python, bash, toml, text")
        elif lang not in RUN | CHECKED | SHOWN:
            problems.append(f"{name}:{line}: code block language {lang!r}; expected one of python, bash, toml, text")
        blocks.append(Block(line, lang, token.content, skip))
    return blocks, problems


def _page_id(path: Path) -> str:
    return str(path.relative_to(ROOT))


def _env(cache: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env["METIS_EVAL_CACHE"] = str(cache)
    env.setdefault("SDL_VIDEODRIVER", "offscreen")
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("NO_MKDOCS_2_WARNING", "1")
    return env


def _tail(path: Path, lines: int = 40) -> str:
    return "\n".join(path.read_text(encoding="utf-8", errors="replace").splitlines()[-lines:])


class DocsRun:
    """What the documentation tests run, all started at once in the background, each waited for by its test.

    The python blocks of each page run in a process of their own forked from one that has
    imported the heavy dependencies once (``PRELOAD``, ``tests/docs_runner.py``), ``JOBS``
    pages at a time; the bash blocks run as their own processes, ``JOBS`` at a time, and the site
    builds beside them. Each page has its own empty reference cache.
    """

    def __init__(self, root: Path, pages: list[Path], build: bool) -> None:
        self.root = root
        self.texts = {page: page.read_text(encoding="utf-8") for page in pages}
        self.blocks = {page: code_blocks(self.texts[page], _page_id(page)) for page in pages}
        self._procs: list[subprocess.Popen] = []
        self._python: dict[Path, Path] = {}  # page -> its result file
        self._bash: dict[tuple[Path, int], concurrent.futures.Future] = {}
        self._bash_pool = concurrent.futures.ThreadPoolExecutor(max_workers=JOBS)
        self._closing = False
        self._lock = threading.Lock()
        self._site: tuple[subprocess.Popen, Path, float] | None = None
        self._runner: tuple[subprocess.Popen, Path, float] | None = None
        for sub in ("logs", "python", "bash", "cache"):
            (root / sub).mkdir()
        self._start_python(pages)
        if build and importlib.util.find_spec("mkdocs") is not None:
            cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(root / "site")]
            self._site = self._start("mkdocs", cmd, ROOT, _env(root / "cache" / "site"), 600)
        for page in pages:
            runnable = [b for b in self.blocks[page][0] if b.skip_reason is None and b.lang == "bash"]
            for k, block in enumerate(runnable):
                work = root / "bash" / f"{_slug(page)}-{k}"
                work.mkdir()
                for name in ("configs", "agents"):
                    (work / name).symlink_to(ROOT / name)
                script = root / "bash" / f"{_slug(page)}-{k}.sh"  # beside the folder, not in it
                script.write_text(block.code, encoding="utf-8")
                cmd = ["bash", "-euo", "pipefail", str(script)]
                run = self._bash_pool.submit(self._run, f"{_slug(page)}-bash-{k}", cmd, work, _env(self._cache(page)))
                self._bash[page, block.line] = run

    def _cache(self, page: Path) -> Path:
        """The page's reference cache: its python and bash blocks share it."""
        return self.root / "cache" / _slug(page)

    def _start(self, name: str, cmd: list[str], cwd: Path, env: dict[str, str], timeout_s: float):
        log = self.root / "logs" / name
        with self._lock, open(f"{log}.out", "wb") as out, open(f"{log}.err", "wb") as err:
            if self._closing:
                raise RuntimeError("closed")
            # a process group of its own: a kill reaches what it started too (a command, a page's process)
            proc = subprocess.Popen(
                cmd, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=err, start_new_session=True
            )
            self._procs.append(proc)
        return proc, log, time.monotonic() + timeout_s

    def _run(self, name: str, cmd: list[str], cwd: Path, env: dict[str, str]) -> tuple[int | None, Path]:
        """In the pool: run a bash block; its exit status (None: it ran past its time) and its log's stem."""
        proc, log, deadline = self._start(name, cmd, cwd, env, BLOCK_TIMEOUT_S)
        try:
            return proc.wait(timeout=max(deadline - time.monotonic(), 1)), log
        except subprocess.TimeoutExpired:
            _kill(proc)
            return None, log

    def _start_python(self, pages: list[Path]) -> None:
        specs = []
        for page in pages:
            python = [(b.line, b.code) for b in self.blocks[page][0] if b.skip_reason is None and b.lang == "python"]
            if not python:
                continue
            slug = _slug(page)
            self._python[page] = self.root / "python" / f"{slug}.json"
            specs.append(
                {
                    "id": _page_id(page),
                    "source": self.texts[page],
                    "blocks": python,
                    "work": str(self.root / "python" / slug),
                    "env": {"METIS_EVAL_CACHE": str(self._cache(page))},
                    "output": str(self.root / "python" / f"{slug}.log"),
                    "result": str(self._python[page]),
                }
            )
        if not specs:
            return
        spec_path = self.root / "python" / "spec.json"
        spec = {"timeout_s": BLOCK_TIMEOUT_S, "preload": PRELOAD, "jobs": JOBS, "pages": specs}
        spec_path.write_text(json.dumps(spec), encoding="utf-8")
        runner = (Path(__file__).parent / "docs_runner.py").read_text(encoding="utf-8")
        # -c, as for a page's own interpreter: the current folder (the page's) first on sys.path
        cmd = [sys.executable, "-c", runner, str(spec_path)]
        env = _env(self.root / "cache" / "runner")  # each page sets its own
        self._runner = self._start("python", cmd, self.root / "python", env, (BLOCK_TIMEOUT_S + 60) * len(specs) + 120)

    def python_failure(self, page: Path) -> str | None:
        """Wait for the page's python blocks; what went wrong, or None."""
        result_path = self._python[page]
        proc, log, deadline = self._runner
        rel = _page_id(page)
        lines = [b.line for b in self.blocks[page][0] if b.skip_reason is None and b.lang == "python"]
        output = result_path.with_suffix(".log")
        while not result_path.exists():
            if proc.poll() is not None and not result_path.exists():
                printed = _tail(output) if output.exists() else "(the page had not started)"
                return (
                    f"{rel}: the interpreter running the python blocks (lines {lines}) exited {proc.returncode}"
                    f" before the page's result\n--- the page's output ---\n{printed}"
                    f"\n--- the runner's stderr ---\n{_tail(Path(f'{log}.err'))}"
                )
            if time.monotonic() > deadline:
                _kill(proc)
                return f"{rel}: the python blocks (lines {lines}) had no result in time ({BLOCK_TIMEOUT_S} s a page)"
            time.sleep(0.1)
        result = json.loads(result_path.read_text(encoding="utf-8"))
        if result["ok"]:
            return None
        where = f"{rel}:{result['line']}: the python block" if result["line"] else f"{rel}: the python blocks"
        return (
            f"{where} failed (the page's python blocks, run in order in one process, are at lines {lines})"
            f"\n{result['error']}\n--- output ---\n{_tail(output)}"
        )

    def bash_failure(self, page: Path, block: Block) -> str | None:
        """Wait for one bash block; what went wrong, or None."""
        returncode, log = self._bash[page, block.line].result()
        what = f"{_page_id(page)}:{block.line}: bash block"
        if returncode is None:
            return f"{what} ran past {BLOCK_TIMEOUT_S} s\n{_outputs(log)}"
        return None if returncode == 0 else f"{what} exited {returncode}\n{_outputs(log)}"

    def site(self) -> tuple[int | None, list[str]]:
        """Wait for the site build: its exit status (None: it ran past its time) and its output lines."""
        proc, log, deadline = self._site
        try:
            returncode = proc.wait(timeout=max(deadline - time.monotonic(), 1))
        except subprocess.TimeoutExpired:
            _kill(proc)
            returncode = None
        output = Path(f"{log}.out").read_text(errors="replace") + Path(f"{log}.err").read_text(errors="replace")
        return returncode, output.splitlines()

    def close(self) -> None:
        """Stop what still runs (a test failed or was interrupted before waiting for it)."""
        with self._lock:
            self._closing = True  # a block the pool has not started yet never starts
            for proc in self._procs:
                if proc.poll() is None:
                    _kill(proc)
        self._bash_pool.shutdown(cancel_futures=True)


def _kill(proc: subprocess.Popen) -> None:
    """Kill the process and its group (it leads one: ``start_new_session``)."""
    with contextlib.suppress(ProcessLookupError):  # the group is gone already
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def _slug(page: Path) -> str:
    return _page_id(page).replace("/", "__")


def _outputs(log: Path) -> str:
    return f"--- stdout ---\n{_tail(Path(f'{log}.out'))}\n--- stderr ---\n{_tail(Path(f'{log}.err'))}"


@pytest.fixture(scope="module")
def docs_run(request, tmp_path_factory):
    """One :class:`DocsRun` for the module, running what the selected tests of this module check."""
    items = [item for item in request.session.items if getattr(item, "module", None) is request.module]
    pages = [
        item.callspec.params["page"]
        for item in items
        if item.originalname == "test_code_blocks_follow_the_convention_and_run"
    ]
    build = any(item.originalname == "test_the_site_builds_strictly" for item in items)
    run = DocsRun(tmp_path_factory.mktemp("docs"), pages, build)
    yield run
    run.close()


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_code_blocks_follow_the_convention_and_run(page, docs_run):
    """Every block of the page has an allowed language; python and bash run, toml parses."""
    rel = page.relative_to(ROOT)
    blocks, problems = docs_run.blocks[page]
    assert not problems, "\n".join(problems)
    runnable = [b for b in blocks if b.skip_reason is None]
    for block in runnable:
        if block.lang == "toml":
            try:
                tomllib.loads(block.code)
            except tomllib.TOMLDecodeError as error:
                pytest.fail(f"{rel}:{block.line}: toml block does not parse: {error}")
    if any(b.lang == "python" for b in runnable):  # tracebacks name the file and line
        failure = docs_run.python_failure(page)
        if failure:
            pytest.fail(failure, pytrace=False)
    for block in (b for b in runnable if b.lang == "bash"):
        failure = docs_run.bash_failure(page, block)
        if failure:
            pytest.fail(failure, pytrace=False)


def test_the_runner_keeps_pages_apart_and_names_a_failing_block(tmp_path):
    """A page's python blocks share a namespace; the next page sees nothing of it; a failure names its line."""
    pages = {
        "first.md": [
            (3, "import sys\nsys.modules['_left_by_first'] = sys\nx = 1\n"),
            (9, "print(x)\nraise ValueError(x)\n"),
        ],
        "second.md": [
            (5, "import os, sys\nassert '_left_by_first' not in sys.modules and 'x' not in globals()\n"),
            (8, "assert os.environ['PROBE'] == 'second.md' and os.listdir() == []\n"),
        ],
        "third.md": [(2, "import os\nos._exit(3)\n")],
    }
    specs = []
    for name, blocks in pages.items():
        specs.append(
            {
                "id": name,
                "source": "\n" * 20,
                "blocks": blocks,
                "work": str(tmp_path / name.removesuffix(".md")),
                "env": {"PROBE": name},
                "output": str(tmp_path / f"{name}.log"),
                "result": str(tmp_path / f"{name}.json"),
            }
        )
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"timeout_s": 60, "preload": ["json"], "jobs": 2, "pages": specs}), encoding="utf-8")
    runner = (Path(__file__).parent / "docs_runner.py").read_text(encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-c", runner, str(spec)], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    first, second, third = (json.loads((tmp_path / f"{name}.json").read_text()) for name in pages)
    assert (first["ok"], first["line"]) == (False, 9)
    assert 'File "first.md", line 11' in first["error"] and first["error"].endswith("ValueError: 1\n")
    assert (tmp_path / "first.md.log").read_text() == "1\n"
    assert second["ok"], second["error"]
    assert not third["ok"] and "exited 3" in third["error"]


def test_the_fence_parser_sees_fences_in_lists_tildes_and_admonitions():
    text = textwrap.dedent(
        """\
        # probe

        - a list item

          ```bash
          echo in a list
          ```

        ~~~python
        print("tildes")
        ~~~

        !!! note
            <!-- not run: inside an admonition -->
            ```bash
            exit 1
            ```

        ```
        no language
        ```

        <!-- not run: -->
        ```yaml
        a: 1
        ```
        """
    )
    blocks, problems = code_blocks(text, "probe.md")
    assert [(b.line, b.lang, b.skip_reason) for b in blocks] == [
        (5, "bash", None),
        (9, "python", None),
        (15, "bash", "inside an admonition"),
        (19, "", None),
        (24, "yaml", ""),
    ]
    assert blocks[0].code == "echo in a list\n" and blocks[2].code == "exit 1\n"
    assert problems == [
        "probe.md:19: a code block without a language; expected one of python, bash, toml, text",
        "probe.md:24: '<!-- not run: REASON -->' needs a reason",
        "probe.md:24: code block language 'yaml'; expected one of python, bash, toml, text",
    ]


def test_the_readme_is_a_short_front_page():
    lines = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert lines <= README_MAX_LINES, (
        f"README.md has {lines} lines; at most {README_MAX_LINES} (the rest goes to docs/)"
    )


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_pages_name_nothing_outside_the_repository(page):
    text = page.read_text(encoding="utf-8")
    found = [(text[: text.index(word)].count("\n") + 1, word) for word in FORBIDDEN if word in text]
    assert not found, "\n".join(f"{page.relative_to(ROOT)}:{line}: {word!r}" for line, word in found)


def test_the_site_builds_strictly(docs_run):
    """``mkdocs build --strict``: a broken link or anchor, a page missing from the nav, a docstring warning fail."""
    assert importlib.util.find_spec("mkdocs") is not None, (
        "mkdocs is missing: it is in the dev extra (pip install -e '.[dev]')"
    )
    returncode, output = docs_run.site()
    warnings = [line for line in output if "WARNING" in line or "ERROR" in line]
    assert returncode is not None, "mkdocs build --strict ran past 600 s:\n" + "\n".join(output[-40:])
    assert returncode == 0, "mkdocs build --strict failed:\n" + "\n".join(warnings or output[-40:])
    assert (docs_run.root / "site" / "index.html").is_file()
