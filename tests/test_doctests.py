"""The examples in the docstrings of the public API of langevin and md.analysis run, and give
what they show."""

import doctest
import importlib

import pytest

MODULES = ["langevin", "langevin.ensemble", "langevin.chain", "langevin.spatial", "langevin.schemes",
           "md.analysis", "md.analysis.interface", "md.analysis.profiles", "md.analysis.models",
           "md.analysis.vdf", "md.analysis.steady", "md.analysis.covariance"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    res = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.failed == 0, f"{res.failed} of {res.attempted} examples failed in {name}"


def test_the_main_entry_points_have_examples():
    import langevin
    import md.analysis

    for fn in (langevin.integrate, langevin.integrate_spatial, langevin.stationary_chain_moments,
               md.analysis.Profiles, md.analysis.fit_interface, md.analysis.SlabVDF,
               md.analysis.RotatedMoments):
        assert ">>>" in (fn.__doc__ or ""), fn.__qualname__
    assert ">>>" in md.analysis.__doc__ and ">>>" in langevin.__doc__
