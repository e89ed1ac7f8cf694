"""Issue 15 item 6: docs/cli.md is generated from the parsers and must not go stale."""
from pathlib import Path

from neuralatlas.cli.reference import main, render_markdown

DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


def test_docs_cli_md_is_current():
    assert DOC.is_file(), "run: python -m neuralatlas.cli.reference -o docs/cli.md"
    assert DOC.read_text(encoding="utf-8") == render_markdown(), \
        "docs/cli.md is stale: run python -m neuralatlas.cli.reference -o docs/cli.md"


def test_reference_covers_every_command_and_option(tmp_path):
    from neuralatlas.cli.main import build_parser

    text = render_markdown()
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices
    for name, p in sub.items():
        assert f"## neuralatlas {name}\n" in text
        for a in p._actions:
            for s in a.option_strings:
                if a.help != "==SUPPRESS==" and s not in ("-h", "--help", "-v", "--verbose", "--debug", "-q", "--quiet"):
                    assert f"`{s}`" in text, (name, s)
    stale = tmp_path / "cli.md"
    stale.write_text(text.replace("## neuralatlas fit", "## neuralatlas fitt"))
    assert main(["--check", str(stale)]) == 1
    stale.write_text(text)
    assert main(["--check", str(stale)]) == 0
