"""The examples in the docstrings of kramers run and print what they say (doctest)."""

import doctest
import importlib
import pkgutil

import pytest

import kramers


def _modules():
    names = ["kramers"]
    for info in pkgutil.walk_packages(kramers.__path__, "kramers."):
        if not info.name.endswith("__main__"):
            names.append(info.name)
    return names


@pytest.mark.parametrize("name", _modules())
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in finder.find(mod, name, globs={}):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"


def test_the_main_entry_points_have_examples():
    from kramers import analytic, fem

    for obj in (fem.solve, analytic.PerturbativeSolution):
        assert ">>>" in (obj.__doc__ or ""), obj
