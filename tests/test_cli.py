"""Console script: help, the monolith subcommand, clean usage errors, no DOLFINx import."""

import subprocess
import sys

import numpy as np
import pytest

from hydrogel_dolfinx import monolith as mono
from hydrogel_dolfinx.cli import main, parse_fraction


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "usage: hydrogel-dolfinx" in out
    assert "monolith" in out


@pytest.mark.parametrize(("text", "value"), [("1/133", 1 / 133), ("0.05", 0.05),
                                             ("5e-2", 0.05), (" 1/20 ", 0.05), ("-2", -2.0)])
def test_parse_fraction(text, value):
    assert parse_fraction(text) == value


@pytest.mark.parametrize("text", ["", "abc", "1/0", "1/2/3", "1/x", "inf", "nan"])
def test_parse_fraction_rejects(text):
    with pytest.raises(ValueError, match=repr(text)):
        parse_fraction(text)


def test_monolith_writes_tables_and_figure(tmp_path, capsys):
    assert main(["monolith", "--n-omega", "1/20,1/133", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "J0 = 4.00762" in out and "J0 = 8.99301" in out
    for name in ("monolith_1_20.csv", "monolith_1_133.csv", "monolith.png"):
        assert (tmp_path / name).stat().st_size > 0
        assert f"wrote {tmp_path / name}" in out
    assert (tmp_path / "monolith.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = np.loadtxt(tmp_path / "monolith_1_133.csv", delimiter=",")
    phi, J, pressure, K, ratio, mu = table.T
    # default grid: 8 rows from free swelling (Π = 0) to Π = 10 NkT
    assert len(phi) == 8 and phi[0] == 1.0
    assert pressure[0] == pytest.approx(0.0, abs=1e-12)
    assert pressure[-1] == pytest.approx(10.0, rel=1e-10)
    ref = mono.monolith_table(1 / 133, phi)
    for column, key in zip(table.T, ["phi", "J", "pressure", "K", "pressure_over_K", "mu"],
                           strict=True):
        np.testing.assert_allclose(column, ref[key], rtol=1e-11, atol=1e-15)


def test_monolith_explicit_phi_and_no_figure(tmp_path, capsys):
    assert main(["monolith", "--n-omega", "0.0075", "--chi", "0.4", "--phi", "1.5,2",
                 "--out", str(tmp_path), "--no-figure"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["monolith_0.0075.csv"]
    table = np.loadtxt(tmp_path / "monolith_0.0075.csv", delimiter=",")
    np.testing.assert_array_equal(table[:, 0], [1.5, 2.0])
    j0 = mono.free_swelling_ratio(0.0075, 0.4)
    assert f"J0 = {j0:.6g}" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["--n-omega", "-1"], "--n-omega"),
        (["--n-omega", "0"], "--n-omega"),
        (["--n-omega", "1/20,abc"], "--n-omega"),
        (["--chi", "x"], "--chi"),
        (["--phi", "0"], "--phi"),
        (["--phi", "1.2,5"], "--phi"),  # 5 > J0 = 4.00762 for NΩ = 1/20
        (["--phi", "1/0"], "--phi"),
    ],
)
def test_monolith_bad_input_is_a_usage_error(argv, names, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["monolith", *argv, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "hydrogel-dolfinx: error: " in err and names in err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing written before validation


def test_monolith_does_not_import_dolfinx(tmp_path):
    # a fresh interpreter: this test process may have imported DOLFINx for other tests
    code = (
        "import sys\n"
        "from hydrogel_dolfinx.cli import main\n"
        f"main(['monolith', '--no-figure', '--out', {str(tmp_path)!r}])\n"
        "heavy = [m for m in sys.modules if m.split('.')[0] in ('dolfinx', 'petsc4py', 'ufl')]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["--step", "-1"], "--step: step must be > 0"),
        (["--min-step", "0.5"], "--min-step: steps must satisfy"),
        (["--n", "1"], "--n: n must be an integer >= 2"),
        (["--n-omega", "abc"], "--n-omega: cannot parse 'abc'"),
        (["--surface-spacing", "0.3"], "--surface-spacing: mesh too coarse"),
        (["--n-omega", "1/20", "--target-phi", "4.5"], "--target-phi: target_phi must lie"),
        (["--core-particles", "0,99"], "--core-particles: core_particles must be distinct"),
        (["--resolution", "ultra"], "--resolution: invalid choice"),
    ],
)
def test_compress_bad_input_names_the_option(argv, names, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["compress", *argv, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert names in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing written before validation


def test_compress_options_come_from_the_parameter_declarations():
    # every parameter has its option, with the declared default in its help
    from hydrogel_dolfinx.cli import build_parser
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.parameters import default_text, option, specs
    from hydrogel_dolfinx.protocols.stepping import CompressionControl

    parser = build_parser()
    compress = next(a for a in parser._subparsers._group_actions[0].choices.values()
                    if a.prog.endswith("compress"))
    options = {o: a for a in compress._actions for o in a.option_strings}
    for cls in (PackingConfig, CompressionControl):
        for name, (f, _) in specs(cls).items():
            action = options[option(name)]
            assert action.default is None  # unset: the dataclass default applies
            assert f"(default {default_text(f)})" in action.help.replace("%%", "%"), name


@pytest.mark.parametrize("given, expected", [(None, "1"), ("3", "3")])
def test_import_sets_one_blas_thread_unless_the_user_chose(given, expected):
    # one MPI rank or ensemble worker per core: a BLAS thread per core in each would
    # oversubscribe the cores; a value the user set is kept
    import os

    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    if given is not None:
        env["OPENBLAS_NUM_THREADS"] = given
    code = ("import hydrogel_dolfinx, os; "
            "print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == [expected, "1"]
