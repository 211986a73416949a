"""What segment says before it runs: units a LAS file declares, outdoor scans for the indoor
models, sites too large for one run."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.data.blocks import BlockConfig
from icm3d_cli.errors import InputError
from icm3d_cli.pipeline.segment import check_area, scale_hint, unit_warning

UTM_METRES = ('PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257]],'
              'UNIT["degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],UNIT["metre",1],'
              'AUTHORITY["EPSG","32632"]]')
US_FEET = UTM_METRES.replace('UNIT["metre",1]', 'UNIT["US survey foot",0.304800609601219]')
WKT2_GEOGRAPHIC = ('GEOGCRS["WGS 84",DATUM["WGS 84",ELLIPSOID["WGS 84",6378137,298.257,LENGTHUNIT["metre",1]]],'
                   'CS[ellipsoidal,2],AXIS["lat",north,ANGLEUNIT["degree",0.0174532925199433]]]')
WKT2_FEET = ('PROJCRS["NAD83 / NY Long Island (ftUS)",BASEGEOGCRS["NAD83",DATUM["NAD83",ELLIPSOID["GRS 1980",6378137,'
             '298.257,LENGTHUNIT["metre",1]]]],CONVERSION["SPCS83",METHOD["LCC"],PARAMETER["Easting",984250,'
             'LENGTHUNIT["US survey foot",0.304800609601219]]],CS[Cartesian,2],AXIS["x",east,'
             'LENGTHUNIT["US survey foot",0.304800609601219]]]')
BOUND_FEET = (f'BOUNDCRS[SOURCECRS[{WKT2_FEET}],TARGETCRS[{WKT2_GEOGRAPHIC}],ABRIDGEDTRANSFORMATION["t",METHOD["H"],'
              'PARAMETER["Scale difference",0,SCALEUNIT["parts per million",1E-06]]]]')
GEOGRAPHIC = 'GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257]],UNIT["degree",0.0174532925199433]]'


def _las(tmp_path, name, wkt=None, geokey_units=None):
    laspy = pytest.importorskip("laspy")
    from laspy.vlrs import known

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets, header.scales = [512000.0, 5400000.0, 0.0], [0.01] * 3
    if wkt:
        header.vlrs.append(known.WktCoordinateSystemVlr(wkt))
        header.global_encoding.wkt = True
    if geokey_units:
        keys = known.GeoKeyDirectoryVlr()
        keys.geo_keys_header = known.GeoKeysHeaderStructs()
        keys.geo_keys_header.key_directory_version, keys.geo_keys_header.number_of_keys = 1, 1
        entry = known.GeoKeyEntryStruct()
        entry.id, entry.count, entry.value_offset = 3076, 1, geokey_units
        keys.geo_keys = [entry]
        header.vlrs.append(keys)
    las = laspy.LasData(header)
    las.x, las.y, las.z = np.array([512001.0, 512301.0]), np.array([5400001.0, 5400002.0]), np.array([1.0, 2.0])
    las.write(str(tmp_path / name))
    return tmp_path / name


def test_the_units_a_las_file_declares_are_read_and_named(tmp_path):
    from icm3d_cli.io import read_scan

    assert read_scan(_las(tmp_path, "m.las", UTM_METRES)).units == ("metre", 1.0)
    name, metres = read_scan(_las(tmp_path, "ft.las", US_FEET)).units
    assert name == "US survey foot" and metres == pytest.approx(1200 / 3937)
    assert read_scan(_las(tmp_path, "geo.las", GEOGRAPHIC)).units is None  # degrees: no length unit
    assert read_scan(_las(tmp_path, "geo2.las", WKT2_GEOGRAPHIC)).units is None  # not its ellipsoid's metres
    for name, wkt in (("feet2.las", WKT2_FEET), ("bound.las", BOUND_FEET)):  # not the bound CRS's ppm
        assert read_scan(_las(tmp_path, name, wkt)).units == ("US survey foot", 0.304800609601219), name
    assert read_scan(_las(tmp_path, "keys.las", geokey_units=9003)).units[0] == "US survey foot"
    assert read_scan(_las(tmp_path, "none.las")).units is None
    from typer.testing import CliRunner

    from icm3d_cli.cli.app import app

    info = CliRunner().invoke(app, ["info", "--json", str(tmp_path / "ft.las")])
    assert info.exit_code == 0 and '"units": {"name": "US survey foot", "metres": 0.30480060960' in info.stdout

    xyz = np.array([[0.0, 0, 0], [300.0, 1, 1]])  # 300 units across
    assert unit_warning(xyz, 1.0, ("metre", 1.0)) is None  # declared metres: no millimetre guess
    assert "millimetres" in unit_warning(xyz, 1.0, None) or "centimetres" in unit_warning(xyz, 1.0, None)
    feet = unit_warning(xyz, 1.0, ("US survey foot", 1200 / 3937))
    assert "declares US survey foot" in feet and "--scale 0.3048006096" in feet
    assert unit_warning(xyz, 1200 / 3937, ("US survey foot", 1200 / 3937)) is None  # the --scale it names
    inverse = unit_warning(xyz, 3937 / 1200, ("US survey foot", 1200 / 3937))
    assert "does not turn that into metres" in inverse and "--scale 0.3048006096" in inverse
    assert "does not turn that into metres" in unit_warning(xyz, 0.001, ("metre", 1.0))


def test_an_outdoor_sized_scan_is_named_for_the_indoor_models_and_a_large_metre_site_is_not_a_units_mistake():
    xyz = np.array([[0.0, 0, 0], [120.0, 100, 15]])
    hint = scale_hint(xyz, 1.0, 0.04, "indoor-synthetic")
    assert "trained on indoor rooms only" in hint and "docs/custom-data.md" in hint
    assert scale_hint(xyz, 1.0, 0.04, "my-forest-model") is None  # a model of one's own: no hint
    assert scale_hint(np.array([[0.0, 0, 0], [40.0, 20, 6]]), 1.0, 0.04, "indoor-synthetic") is None  # a hall
    site = np.array([[0.0, 0, 0], [1200.0, 1200, 30]])
    with pytest.raises(InputError, match="split it into tiles"):
        check_area(site, BlockConfig(), metres=True)
    with pytest.raises(InputError, match="check its units"):
        check_area(site, BlockConfig())
    from icm3d_cli.pipeline.segment import declared_metres

    feet = ("US survey foot", 1200 / 3937)
    assert declared_metres(feet, 1200 / 3937) and not declared_metres(feet, 3937 / 1200) and not declared_metres(None, 1.0)
    assert declared_metres(("metre", 1.0), 1.0) and not declared_metres(("metre", 1.0), 0.001)


def test_a_few_far_points_do_not_make_a_room_outdoor_nor_millimetres():
    """A laser scan of a room sees through its windows: a few points far out must not turn the
    hints (outdoor, units) nor the area check against it."""
    rng = np.random.default_rng(0)
    room = rng.random((5000, 3)) * (8.0, 6.0, 3.0)
    strays = np.array([[150.0, 3.0, 1.0], [4.0, -420.0, 2.0], [600.0, 500.0, 40.0]])  # 0.06 % of the points
    xyz = np.r_[room, strays]
    assert scale_hint(xyz, 1.0, 0.04, "indoor-synthetic") is None
    assert scale_hint(room * (15, 15, 1), 1.0, 0.04, "indoor-synthetic")  # a 120 m site stays one
    assert unit_warning(xyz) is None
    assert "millimetres" in unit_warning(room * 1000)  # a room in millimetres is still found
    far = np.r_[room, [[3000.0, 2500.0, 1.0]]]
    with pytest.raises(InputError, match="only because of a few far points") as info:
        check_area(far, BlockConfig(), metres=True)
    assert "8 x 6 m" in str(info.value) and "crop those points" in str(info.value)
    check_area(xyz, BlockConfig())  # 600 m x 920 m of windows: under the limit, tiled (only occupied windows cost)


def test_a_scan_without_colours_is_warned_of_for_a_model_that_takes_them():
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.segment import SegmentOptions, scan_warnings

    model = open_model("indoor-synthetic")
    xyz = np.random.default_rng(0).random((2000, 3)).astype(np.float32) * [5, 4, 2.5]
    grey = scan_warnings(xyz, model, SegmentOptions(), coloured=False)
    assert any("it has no colours, and indoor-synthetic was trained with them" in m for m in grey)
    assert not any("colours" in m for m in scan_warnings(xyz, model, SegmentOptions(), coloured=True))


def test_newcomers_mistakes_get_their_fix_named(tmp_path):
    from typer.testing import CliRunner

    from icm3d_cli.cli.app import app
    from icm3d_cli.io import write_scan
    from icm3d_cli.scan import Scan

    runner = CliRunner()
    scans = tmp_path / "my-data"
    scans.mkdir()
    write_scan(scans / "a.ply", Scan(xyz=np.random.default_rng(1).random((50, 3)), extra={"seg_id": np.ones(50, np.int32)}))
    result = runner.invoke(app, ["convert", str(scans / "a.ply"), str(tmp_path / "a.las")])
    assert result.exit_code == 2 and "icm3d export --to las" in result.stderr
    result = runner.invoke(app, ["train", "--data", str(scans), "-o", str(tmp_path / "run")])
    assert result.exit_code == 2 and f"folder:{scans}" in result.stderr
    (scans / "classes.txt").write_text("chair\n")
    result = runner.invoke(app, ["train", "-c", "tiny-test", "--data", f"folder:{scans}", "--set", 'data.val=""',
                                 "-o", str(tmp_path / "run")])
    assert result.exit_code == 3 and "its other fields: seg_id" in result.stderr and "--fields" in result.stderr
    (tmp_path / "run2" / "checkpoints").mkdir(parents=True)
    result = runner.invoke(app, ["segment", str(scans / "a.ply"), "-m", str(tmp_path / "run2"), "-o", str(tmp_path / "o")])
    assert result.exit_code == 4 and "checkpoints/best" in result.stderr
