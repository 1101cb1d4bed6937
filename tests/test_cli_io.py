"""``hdhair info`` / ``hdhair convert`` through pipeline.cli.app."""
import json

import numpy as np
import pytest
from extras import need_module

from kernels.strands import Strands
from pipeline.cli import app as cli
from pipeline.io.formats import load_strands, save_strands

#: the optional extra (module, extra) a format needs
EXTRA = {".usda": ("pxr", "usd"), ".abc": ("alembic3d", "alembic")}


@pytest.fixture(scope="module")
def hair_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    rng = np.random.default_rng(0)
    inside = [np.array([0.0, 1.6, 0.0]) + np.cumsum(rng.normal(0, 0.002, (n, 3)), axis=0) for n in (10, 20, 30)]
    s = Strands.from_list(inside + [np.array([[0.05, 1.5, 0.0]]), np.array([[2.0, 0.0, 0.0], [2.0, 0.1, 0.0]])])
    path = d / "in.data"
    save_strands(s, path)
    return path, s


def test_info_json(hair_file, capsys):
    path, s = hair_file
    assert cli.main(["info", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["strands"] == 5 and d["points"] == 63 and d["single_point_strands"] == 1
    L = s.lengths()
    assert d["length_m"]["max"] == pytest.approx(L.max()) and d["length_m"]["mean"] == pytest.approx(L.mean())
    assert d["inside_fraction"] == pytest.approx(61 / 63) and d["fits_grid"] is False
    assert d["points_per_strand"] == {"min": 1.0, "mean": 63 / 5, "max": 30.0}


def test_info_text(hair_file, capsys):
    path, _ = hair_file
    assert cli.main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "strands: 5  points: 63" in out and "fits: no" in out and "96.83% of points" in out


@pytest.mark.parametrize("ext", [".hair", ".ply", ".obj", ".npz", ".usda", ".abc"])
def test_convert_roundtrip(hair_file, tmp_path, capsys, ext):
    if ext in EXTRA:
        need_module(*EXTRA[ext])
    path, s = hair_file
    out = tmp_path / f"out{ext}"
    assert cli.main(["convert", str(path), str(out)]) == 0
    assert "wrote 5 strands, 63 points" in capsys.readouterr().out
    back = load_strands(out)
    assert np.array_equal(back.offsets, s.offsets)
    np.testing.assert_allclose(back.points, s.points, rtol=2e-7, atol=1e-7)


def test_convert_options(hair_file, tmp_path):
    path, s = hair_file
    assert cli.main(["convert", str(path), str(tmp_path / "a.data"), "--min-points", "2"]) == 0
    assert load_strands(tmp_path / "a.data").equals(s.filter_by_length(min_points=2))
    assert cli.main(["convert", str(path), str(tmp_path / "a.ply"), "--ascii"]) == 0
    assert (tmp_path / "a.ply").read_bytes().startswith(b"ply\nformat ascii")


def test_convert_alembic_units(hair_file, tmp_path):
    need_module(*EXTRA[".abc"])
    path, s = hair_file
    assert cli.main(["convert", str(path), str(tmp_path / "m.abc"), "--abc-units", "m"]) == 0
    assert load_strands(tmp_path / "m.abc").equals(s)


@pytest.mark.parametrize("argv, match", [
    (["info", "/nonexistent/x.data"], "file does not exist"),
    (["info", "FILE.xyz"], "unknown strand file extension"),
    (["convert", "IN", "OUT.xyz"], "unknown strand file extension"),
    (["bogus"], "invalid choice"),
    (["info"], "required"),
    ([], "COMMAND"),
])
def test_errors_exit_2(hair_file, tmp_path, capsys, argv, match):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err
    if argv:
        assert "hdhair: error: " in err


@pytest.mark.parametrize("opt, out, match", [(["--abc-units", "cm"], "o.data", "--abc-units applies only to .abc"),
                                              (["--ascii"], "o.obj", "--ascii applies only to .ply")])
def test_convert_option_errors(hair_file, tmp_path, capsys, opt, out, match):
    assert cli.main(["convert", str(hair_file[0]), str(tmp_path / out)] + opt) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / out).exists()


def test_bad_file_exit_2(tmp_path, capsys):
    (tmp_path / "bad.hair").write_bytes(b"NOPE" + b"\0" * 124)
    assert cli.main(["info", str(tmp_path / "bad.hair")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hdhair: error: ") and "bad.hair" in err and "wrong magic" in err


def test_parser_is_extensible(capsys):
    def register_hello(sub):
        p = sub.add_parser("hello")
        p.add_argument("--n", type=int, default=1)
        p.set_defaults(func=lambda a: print("hi" * a.n) or 0)

    parser = cli.build_parser(cli.REGISTRARS + [register_hello])
    args = parser.parse_args(["hello", "--n", "2"])
    assert args.func(args) == 0 and capsys.readouterr().out.strip() == "hihi"
    assert {"info", "convert", "hello"} <= set(parser._subparsers._group_actions[0].choices)
    assert cli.main(["--help"]) == 0


def test_convert_keeps_groom_attributes(hair_file, tmp_path, capsys):
    """.ply (all four) -> .npz keeps them; --min-points drops the 1-point strand's values too."""
    path, s = hair_file
    rng = np.random.default_rng(1)
    attrs = {"widths": rng.uniform(3e-5, 1e-4, s.num_points).astype(np.float32),
             "guide": np.array([1, 0, 0, 1, 0], bool), "group_id": np.array([3, 1, 4, 1, 5], np.int32),
             "color": (rng.integers(0, 256, (5, 3)) / 255).astype(np.float32)}
    save_strands(s, tmp_path / "a.ply", **attrs)
    assert cli.main(["convert", str(tmp_path / "a.ply"), str(tmp_path / "b.npz"), "--min-points", "2"]) == 0
    out = capsys.readouterr().out
    assert "wrote 4 strands, 62 points" in out and "attributes passed on: widths, guide, group_id, color" in out
    from pipeline.io.formats import load_strands_file

    back, got = load_strands_file(tmp_path / "b.npz")
    keep = s.counts >= 2
    assert back.equals(s.subset(keep))
    assert np.array_equal(got["widths"], attrs["widths"][np.repeat(keep, s.counts)])
    for k in ("guide", "group_id"):
        assert np.array_equal(got[k], attrs[k][keep])
    np.testing.assert_allclose(got["color"], attrs["color"][keep], atol=1e-6)


def test_convert_input_units(hair_file, tmp_path):
    path, s = hair_file
    assert cli.main(["convert", str(path), str(tmp_path / "mm.npz"), "--units", "mm"]) == 0
    np.testing.assert_allclose(load_strands(tmp_path / "mm.npz").points, s.points / 1000, rtol=1e-6)


def test_convert_hair_to_hair_keeps_every_array_and_the_header(tmp_path, capsys):
    """.hair -> .hair is byte-identical: per-point thickness, transparency and colours
    (differing within a strand) and the header defaults and info survive."""
    from pipeline.io import cem_hair

    rng = np.random.default_rng(2)
    s = Strands.from_lengths(rng.random((30, 3)).astype(np.float32), np.array([5, 7, 18]))
    src = tmp_path / "a.hair"
    src.write_bytes(cem_hair.encode_hair(s, thickness=rng.uniform(1e-5, 1e-4, 30), transparency=rng.random(30),
                                         colors=rng.random((30, 3)), info="another tool", default_thickness=0.5,
                                         default_transparency=0.25, default_color=(0.9, 0.8, 0.7),
                                         default_segments=9))
    assert cli.main(["convert", str(src), str(tmp_path / "b.hair")]) == 0
    assert "widths, transparency, colors" in capsys.readouterr().out
    assert (tmp_path / "b.hair").read_bytes() == src.read_bytes()


def test_convert_peer_hair_to_hair_is_byte_identical(tmp_path):
    from extras import shared_data

    src = shared_data("peer-hair") / "Bangs_100.hair"
    if not src.is_file():
        pytest.skip(f"{src} is missing")
    assert cli.main(["convert", str(src), str(tmp_path / "b.hair")]) == 0
    assert (tmp_path / "b.hair").read_bytes() == src.read_bytes()


@pytest.mark.parametrize("out_ext", [".abc", ".usda"])
def test_convert_hair_cross_format_keeps_what_both_hold(tmp_path, capsys, out_ext):
    """.hair (widths, per-strand colour) -> .abc / .usda keeps both; the reader of the
    output gives them back; .hair -> .npz also keeps the per-point transparency."""
    need_module(*EXTRA.get(out_ext, EXTRA[".usda"]))
    from pipeline.io import cem_hair
    from pipeline.io.formats import load_strands_file

    rng = np.random.default_rng(3)
    s = Strands.from_lengths(rng.random((30, 3)).astype(np.float32), np.array([5, 7, 18]))
    widths = rng.uniform(1e-5, 1e-4, 30).astype(np.float32)
    color = (rng.integers(0, 256, (3, 3)) / 255).astype(np.float32)
    src = tmp_path / "a.hair"
    src.write_bytes(cem_hair.encode_hair(s, widths=widths, color=color, transparency=0.5))
    out = tmp_path / f"b{out_ext}"
    assert cli.main(["convert", str(src), str(out)]) == 0
    assert "attributes passed on: widths, color" in capsys.readouterr().out
    back, got = load_strands_file(out)
    np.testing.assert_allclose(back.points, s.points, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(got["widths"], widths, rtol=1e-6)
    np.testing.assert_allclose(got["color"], color, atol=1e-6)
    assert cli.main(["convert", str(src), str(tmp_path / "c.npz")]) == 0
    _, npz = load_strands_file(tmp_path / "c.npz")
    np.testing.assert_array_equal(npz["transparency"], np.full(30, 0.5, np.float32))
    np.testing.assert_array_equal(npz["color"], color)  # one colour a strand: kept per strand


def test_convert_names_what_the_output_cannot_hold(hair_file, tmp_path, capsys):
    path, s = hair_file
    save_strands(s, tmp_path / "a.ply", widths=1e-4, guide=np.zeros(5, bool), group_id=0)
    assert cli.main(["convert", str(tmp_path / "a.ply"), str(tmp_path / "b.glb")]) == 0
    out = capsys.readouterr().out
    assert "attributes passed on: guide, group_id" in out and "not held by .glb: widths" in out
