"""The installed distribution: import names, the package-dir mapping and the editable install."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import uuid
import zipfile
from importlib import metadata
from pathlib import Path

import pytest
import yaml

import prgcn_modules

REPO = Path(__file__).resolve().parents[2]


def _run_python(code: str, cwd: Path) -> str:
    # A fresh interpreter outside the repository: sys.path holds only what is installed.
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, check=True
    )
    return result.stdout.strip()


def test_distribution_name_and_version():
    assert metadata.version("prgcn-modules") == prgcn_modules.__version__


def test_adapters_and_integrations_are_subpackages_only(tmp_path):
    out = _run_python(
        "import importlib.util as u, prgcn_modules.adapters as a, prgcn_modules.integrations as i;"
        "print(u.find_spec('adapters') is None, u.find_spec('integrations') is None,"
        " a.__name__, i.__name__)",
        tmp_path,
    )
    assert out == "True True prgcn_modules.adapters prgcn_modules.integrations"


def test_editable_install_sees_new_files_in_mapped_folders(tmp_path):
    name = f"_probe_{uuid.uuid4().hex[:8]}"
    probes = [REPO / "adapters" / f"{name}.py", REPO / "integrations" / f"{name}.py"]
    try:
        for probe in probes:
            probe.write_text("VALUE = 42\n")
        out = _run_python(
            f"from prgcn_modules.adapters.{name} import VALUE as a;"
            f"from prgcn_modules.integrations.{name} import VALUE as b; print(a + b)",
            tmp_path,
        )
    finally:
        for probe in probes:
            probe.unlink(missing_ok=True)
    assert out == "84"


def test_library_requirement_on_torch_is_loose():
    requirements = metadata.requires("prgcn-modules") or []
    torch_reqs = [r for r in requirements if r.split(">")[0].split("=")[0].strip() == "torch"]
    assert torch_reqs == ["torch>=2.2"], "the library must not pin torch; the Makefile does"


def test_console_script_points_at_the_cli():
    scripts = metadata.entry_points(group="console_scripts")
    assert [ep.value for ep in scripts if ep.name == "prgcn"] == ["prgcn_modules.cli:main"]


def test_one_source_for_the_version():
    pyproject = (REPO / "pyproject.toml").read_text()
    project = pyproject.split("[project]")[1].split("\n[")[0]
    assert 'dynamic = ["version"]' in project and "\nversion =" not in project
    assert 'version = { attr = "prgcn_modules.__version__" }' in pyproject
    citation = yaml.safe_load((REPO / "CITATION.cff").read_text())
    assert citation["version"] == prgcn_modules.__version__
    assert f"## [{prgcn_modules.__version__}]" in (REPO / "CHANGELOG.md").read_text()


def test_the_citation_names_the_paper_and_the_software():
    citation = yaml.safe_load((REPO / "CITATION.cff").read_text())
    assert citation["cff-version"] == "1.2.0" and citation["type"] == "software"
    assert citation["license"] == "MIT" and "prgcn_modules" in citation["title"]
    paper = citation["preferred-citation"]
    assert paper["title"] == (
        "PR-GCN: A Deep Graph Convolutional Network with Point Refinement for 6D Pose Estimation"
    )
    assert [a["family-names"] for a in paper["authors"]] == ["Zhou", "Wang", "Chen", "Huang"]
    assert paper["year"] == 2021 and "ICCV" in paper["collection-title"]


def test_the_package_is_marked_typed():
    assert (Path(prgcn_modules.__file__).parent / "py.typed").is_file()
    assert 'prgcn_modules = ["py.typed"]' in (REPO / "pyproject.toml").read_text()


def _sources(destination: Path) -> Path:
    """The checkout's files (tracked and new, not ignored) copied to ``destination``: the build
    writes its build/ and egg-info folders there, never into the checkout."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO, capture_output=True, check=True,
    ).stdout.decode().split("\0")  # fmt: skip
    for name in filter(None, listed):
        source = REPO / name
        if source.is_file():
            target = destination / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    return destination


@pytest.mark.slow
def test_the_wheel_installs_in_a_clean_venv_and_runs_the_demo(tmp_path):
    # The wheel `python -m build` makes, in a venv of its own (torch and the other
    # dependencies come from this venv through a .pth: nothing is downloaded), run outside the
    # checkout. The demo is `--quick` made smaller still; tests/integration/test_demo.py checks
    # what it writes.
    src = _sources(tmp_path / "src")
    subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir",
         str(tmp_path / "dist"), str(src)],
        capture_output=True, check=True, timeout=120,
    )  # fmt: skip
    (wheel,) = (tmp_path / "dist").glob("prgcn_modules-*.whl")
    assert wheel.name == f"prgcn_modules-{prgcn_modules.__version__}-py3-none-any.whl"
    names = zipfile.ZipFile(wheel).namelist()
    for shipped in ("prgcn_modules/py.typed", "prgcn_modules/adapters/pvn3d_upstream.py",
                    "prgcn_modules/adapters/densefusion.py",
                    "prgcn_modules/integrations/densefusion_knn.py",
                    "prgcn_modules/integrations/mmengine.py",
                    "prgcn_modules/configs/demo.yaml", "prgcn_modules/configs/demo-quick.yaml",
                    "prgcn_modules/configs/lmo.yaml", "prgcn_modules/configs/study-runs.yaml",
                    "prgcn_modules/configs/models/densefusion-cpu.yaml",
                    *(f"prgcn_modules/configs/studies/{name}.yaml" for name in
                      ("generalization", "ablation", "prn-loss", "segmentation"))):  # fmt: skip
        assert shipped in names
    assert not [
        n for n in names if n.split("/")[0] in ("adapters", "integrations", "configs", "tests")
    ]
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    purelib = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    Path(purelib, "zz_dependencies_from_the_dev_venv.pth").write_text(
        sysconfig.get_paths()["purelib"] + "\n"
    )
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet",
         "--no-deps", "--no-index", str(wheel)],
        capture_output=True, check=True, timeout=120,
    )  # fmt: skip
    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    where = subprocess.run(
        [python, "-c", "import prgcn_modules.integrations as i, prgcn_modules.adapters.pvn3d;"
         "print(i.__file__)"],
        cwd=run_dir, capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    assert where.startswith(purelib) and not where.startswith(str(REPO))
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))
    env.pop("PYTHONPATH", None)
    demo = subprocess.run(
        [venv / "bin" / "prgcn", "demo", "--quick", "--output", "out",
         "--set", "train.time_budget_s=2", "--set", "eval.max_samples=8",
         "--set", "data.synth.num_scenes=2", "--set", "data.synth.frames_per_scene=3",
         "--set", "eval.plots=false", "--set", "eval.bop19=false"],
        cwd=run_dir, env=env, capture_output=True, text=True, timeout=170,
    )  # fmt: skip
    assert demo.returncode == 0, demo.stderr[-3000:]
    assert "not the paper's accuracy" in demo.stdout
    assert (run_dir / "out" / "report.md").is_file() and (run_dir / "out" / "model.pt").is_file()
    studies = subprocess.run(
        [venv / "bin" / "prgcn", "study", "ablation", "--list"],
        cwd=run_dir, env=env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip  # the study files come from the installed package, not the checkout
    assert studies.returncode == 0, studies.stderr[-3000:]
    assert "dgcnn-baseline" in studies.stdout and "94.8" in studies.stdout
