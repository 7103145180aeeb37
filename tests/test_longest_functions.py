"""scripts/longest_functions.py: the longest functions by lines, and a limit that fails."""

from tests.scripts import load_script

SOURCE = """def short():
    return 1


class C:
    @staticmethod
    def long():
        a = 1
        b = 2
        return a + b
"""


def test_it_ranks_functions_by_lines_and_fails_over_the_limit(tmp_path, capsys):
    script = load_script("longest_functions")
    src = tmp_path / "m.py"
    src.write_text(SOURCE)
    assert [n for n, _ in script.functions([src])] == [5, 2]  # the decorator counts
    assert script.main([str(src), "--top", "1", "--limit", "5"]) == 0
    assert "long" in capsys.readouterr().out
    assert script.main([str(src), "--limit", "4"]) == 1


def test_no_function_of_the_package_or_the_app_is_over_80_lines(capsys):
    script = load_script("longest_functions")
    assert script.main(["--limit", "80"]) == 0, capsys.readouterr()
