"""The tutorials run as written (tiny budgets), so that they cannot rot.

Each ``docs/tutorials/*.md`` runs top to bottom in a fresh folder: its ``python`` blocks in one namespace, and the
``plume-rl ...`` lines of its ``bash`` blocks through the CLI (each must exit 0). A block right after an
``<!-- skip -->`` line is not run (e.g. one that opens the viewer).
"""

import re
import shlex
from pathlib import Path

import pytest

from plume_rl.cli import main

TUTORIALS = sorted(p for p in (Path(__file__).parents[1] / "docs" / "tutorials").glob("*.md") if p.stem != "index")
BLOCK = re.compile(r"(?P<skip><!-- skip -->\s*\n)?```(?P<lang>\w+)[^\n]*\n(?P<code>.*?)^```", re.S | re.M)

pytestmark = pytest.mark.usefixtures("one_thread")


def blocks(path: Path) -> list[tuple[str, str]]:
    """The runnable ``(language, code)`` blocks of a tutorial, in order."""
    return [(m["lang"], m["code"]) for m in BLOCK.finditer(path.read_text()) if not m["skip"]]


def test_every_tutorial_has_code():
    assert len(TUTORIALS) >= 8
    for path in TUTORIALS:
        assert any(lang in ("python", "bash") for lang, _ in blocks(path)), path.name


@pytest.mark.parametrize("path", TUTORIALS, ids=[p.stem for p in TUTORIALS])
def test_tutorial_runs(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": f"tutorial_{path.stem.replace('-', '_')}"}
    for lang, code in blocks(path):
        if lang == "python":
            exec(compile(code, f"{path.name}", "exec"), namespace)  # noqa: S102 - the tutorial's own code
        elif lang == "bash":
            for line in code.replace("\\\n", " ").splitlines():
                line = line.strip()
                if line.startswith("plume-rl "):
                    assert main(shlex.split(line)[1:]) == 0, line
