"""What a tool shows its user of each FMU: the documentation page, author and licence, the log
categories, the icon. Both families, both FMI versions."""

import re
import zipfile
from xml.etree import ElementTree as ET

import pytest
from fmpy import read_model_description

from agvfmu.fmi.build import LOG_CATEGORIES, icon_of
from agvfmu.fmi.interface import INTERFACES
from agvfmu.fmi.native.build import NATIVE_MODELS, fmu_file

pytestmark = pytest.mark.build

PNG = b"\x89PNG\r\n\x1a\n"


def _all(fmu_dir, native_dir):
    """(path, model identifier, twin's model, FMI version) of every FMU."""
    for model in INTERFACES:
        yield fmu_dir / f"{model}.fmu", model, model, "2.0"
        for version in ("2.0", "3.0"):
            native = NATIVE_MODELS[model]
            yield native_dir / fmu_file(native, version), native, model, version


def test_every_model_description_names_author_licence_and_described_log_categories(fmu_dir, native_dir):
    for path, _identifier, _, _version in _all(fmu_dir, native_dir):
        with zipfile.ZipFile(path) as archive:
            root = ET.fromstring(archive.read("modelDescription.xml"))
        assert (root.get("author"), root.get("license")) == ("agvfmu developers", "MIT"), path.name
        categories = [(c.get("name"), c.get("description")) for c in root.iterfind("LogCategories/Category")]
        assert categories == list(LOG_CATEGORIES), path.name
        assert all(text for _, text in categories)


def test_every_fmu_carries_its_icon_where_its_fmi_version_looks(fmu_dir, native_dir):
    for path, _identifier, model, version in _all(fmu_dir, native_dir):
        where = "model.png" if version == "2.0" else "terminalsAndIcons/icon.png"
        with zipfile.ZipFile(path) as archive:
            icon = archive.read(where)
        assert icon.startswith(PNG) and icon == icon_of(model), path.name
    assert len({icon_of(m) for m in INTERFACES}) == 3  # one icon per model


def _page(path):
    with zipfile.ZipFile(path) as archive:
        return archive.read("documentation/index.html").decode()


def test_each_page_is_titled_by_its_own_model_and_written_for_the_tools_user(fmu_dir, native_dir):
    for path, identifier, _model, _version in _all(fmu_dir, native_dir):
        page = _page(path)
        assert f"<title>{identifier}</title>" in page and f"<h1>{identifier}</h1>" in page, path.name
        # what it is and how to rebuild it, in words for the user of a tool
        assert "This FMU" in page and "<h2>Rebuilding</h2>" in page and "<h2>Equations</h2>" in page
        # no notes of agvfmu's code generator or its files (none of them is in the FMU)
        for internal in ("tracer", "agv_tracker_native.c", "codegen", "GENERATED", "C twin"):
            assert internal not in page, (path.name, internal)
        assert "agvfmu developers" in page and "MIT" in page


def test_fmi3_pages_use_fmi3s_type_names(fmu_dir, native_dir):
    for path, _identifier, _model, version in _all(fmu_dir, native_dir):
        cells = re.findall(r"<tr><td>[^<]*</td><td>[^<]*</td><td>([^<]*)</td>", _page(path))
        assert cells, path.name
        if version == "3.0":
            assert "Real" not in cells and "Integer" not in cells, (path.name, set(cells))
            assert "Float64" in cells
        else:
            assert "Float64" not in cells and "Real" in cells
    reference3 = _page(native_dir / fmu_file("AGVReferenceNative", "3.0"))
    assert "<td>route_length</td>" in reference3 and "Float64[16]" in reference3  # an array, one row


def test_the_documented_variables_are_the_model_descriptions(fmu_dir, native_dir):
    for path, _identifier, _model, _version in _all(fmu_dir, native_dir):
        md = read_model_description(str(path))
        names = set(re.findall(r"<tr><td>([^<]*)</td>", _page(path)))
        assert names == {v.name for v in md.modelVariables} - {"time"}, path.name
