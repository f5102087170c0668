"""``omnibench doctor`` names what works and what is missing, each missing thing with a fix, and a
probe that aborts its process (as Dr.Jit does with a bad libLLVM) is a finding, not a crash."""

import json
import os

from omnibench.cli import main
from omnibench.doctor import _probe, check_baselines, check_mitsuba


def test_probe_survives_an_aborting_child():
    ok, msg = _probe("import os; os.abort()")
    assert not ok and "aborted" in msg
    ok, msg = _probe("print('fine')")
    assert ok and msg == "fine"


def test_bad_libllvm_is_reported_with_its_fix(monkeypatch, tmp_path):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "libLLVM.so"))  # does not exist
    checks = {c.name: c for c in check_mitsuba()}
    assert not checks["libLLVM"].ok and checks["libLLVM"].required
    assert "libllvm19" in checks["libLLVM"].fix
    assert not checks["mitsuba llvm_ad_rgb"].ok and "not probed" in checks["mitsuba llvm_ad_rgb"].detail


def test_baselines_found_where_the_readme_puts_them(tmp_path, monkeypatch):
    monkeypatch.delenv("OMNIBENCH_OPENSTEREO_REPO", raising=False)
    monkeypatch.delenv("OMNIBENCH_OMNISTEREO_REPO", raising=False)
    weights, checkouts = tmp_path / "weights", tmp_path / "checkouts"
    missing = {c.name: c for c in check_baselines(weights, checkouts)}
    assert not missing["vggt weights"].ok and str(weights / "vggt") in missing["vggt weights"].fix
    assert not missing["omnistereo code"].ok and "git clone" in missing["omnistereo code"].fix
    (weights / "vggt").mkdir(parents=True)
    (weights / "vggt" / "model.pt").write_bytes(b"x")
    ckpt = checkouts / "OmniStereo" / "checkpoints" / "finetune" / "epoch29.tar"
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"x")
    (checkouts / "OmniStereo" / "models").mkdir()
    (checkouts / "OmniStereo" / "models" / "omnistereo.py").write_text("")
    (checkouts / "OmniStereo" / "models" / "__init__.py").write_text("")
    found = {c.name: c for c in check_baselines(weights, checkouts)}
    assert found["vggt weights"].ok and found["omnistereo code"].ok and found["omnistereo weights"].ok
    assert str(checkouts / "OmniStereo" / "models" / "omnistereo.py") in found["omnistereo code"].detail
    # a checkout whose code does not import is reported with the import error
    (checkouts / "OmniStereo" / "models" / "omnistereo.py").write_text("import no_such_module_here\n")
    broken = {c.name: c for c in check_baselines(weights, checkouts)}["omnistereo code"]
    assert not broken.ok and "no_such_module_here" in broken.detail and broken.fix


def test_doctor_cli_text_and_json(capsys):
    rc = main(["doctor"])
    text = capsys.readouterr().out
    assert "mitsuba llvm_ad_rgb" in text and "torch" in text and "omnistereo GPU" in text
    rc_json = main(["doctor", "--json"])
    checks = json.loads(capsys.readouterr().out)
    assert rc == rc_json
    names = {c["name"] for c in checks}
    assert {"python", "omnibench", "libLLVM", "mitsuba llvm_ad_rgb", "mitsuba cuda_ad_rgb", "pyrender osmesa",
            "pyrender egl", "torch", "CUDA devices", "onnxruntime", "TensorRT", "ray", "vggt code",
            "lightstereo weights", "omnistereo GPU"} <= names
    for c in checks:
        assert c["ok"] or c["fix"], c
    assert rc == (1 if any(c["required"] and not c["ok"] for c in checks) else 0)


def _fixes(checks) -> str:
    return "\n".join(c.fix for c in checks)


def test_fix_lines_follow_the_install_kind(monkeypatch, tmp_path):
    from omnibench import doctor

    monkeypatch.setattr(doctor, "_version", lambda dist: None)   # onnxruntime, ray, pyrender all missing
    monkeypatch.chdir(tmp_path)
    wheel = doctor.Install("wheel")
    fixes = _fixes(doctor.check_deploy(wheel) + doctor.check_pyrender(wheel))
    assert "pip install 'omnibench[onnx]'" in fixes and "pip install 'omnibench[ray]'" in fixes
    assert "pip install -e" not in fixes and "'.[" not in fixes
    here = doctor.Install("checkout", tmp_path.resolve())
    assert "pip install -e '.[onnx]'" in _fixes(doctor.check_deploy(here))
    elsewhere = doctor.Install("checkout", tmp_path.resolve() / "src")
    assert f"pip install -e '{tmp_path.resolve() / 'src'}[onnx]'" in _fixes(doctor.check_deploy(elsewhere))
    # the baselines' fixes point at baselines/README.md where there is one
    monkeypatch.delenv("OMNIBENCH_OPENSTEREO_REPO", raising=False)
    vggt_fix = {c.name: c for c in doctor.check_baselines(tmp_path, tmp_path, wheel)}["vggt code"].fix
    assert "not shipped in the wheel" in vggt_fix


def test_install_kind_is_detected_from_the_package_folder_and_pip_metadata(monkeypatch, tmp_path):
    import importlib.metadata

    from omnibench import doctor

    checkout = tmp_path / "src"
    (checkout / "omnibench").mkdir(parents=True)
    (checkout / "pyproject.toml").write_text('[project]\nname = "omnibench"\n')
    assert doctor.detect_install(checkout / "omnibench") == doctor.Install("checkout", checkout.resolve())
    # the real package: this test suite runs from a checkout
    assert doctor.detect_install().kind == "checkout"

    site = tmp_path / "site-packages"
    (site / "omnibench").mkdir(parents=True)

    class Dist:
        def __init__(self, direct_url):
            self.direct_url = direct_url

        def read_text(self, name):
            return self.direct_url if name == "direct_url.json" else None

    def distribution(text):
        return lambda name: Dist(text)

    monkeypatch.setattr(importlib.metadata, "distribution", distribution(None))   # pip install x.whl
    assert doctor.detect_install(site / "omnibench") == doctor.Install("wheel")
    monkeypatch.setattr(importlib.metadata, "distribution",
                        distribution('{"dir_info": {}, "url": "file:///tmp/src"}'))   # pip install . (not -e)
    assert doctor.detect_install(site / "omnibench").kind == "wheel"
    monkeypatch.setattr(importlib.metadata, "distribution",
                        distribution(f'{{"dir_info": {{"editable": true}}, "url": "file://{checkout}"}}'))
    assert doctor.detect_install(site / "omnibench") == doctor.Install("checkout", checkout.resolve())

    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", missing)
    assert doctor.detect_install(site / "omnibench").kind == "wheel"


def test_doctor_cli_follows_the_detected_install(monkeypatch, capsys):
    from omnibench import doctor

    monkeypatch.setattr(doctor, "detect_install", lambda: doctor.Install("wheel"))
    for name in ("check_mitsuba", "check_pyrender", "check_torch", "check_baselines"):
        monkeypatch.setattr(doctor, name, lambda *a: [])
    monkeypatch.setattr(doctor, "_version", lambda dist: None)
    main(["doctor", "-q"])
    out = capsys.readouterr().out
    assert "pip install 'omnibench[onnx]'" in out and "-e '" not in out
    assert "[ok  ]" not in out   # -q: only what is not ok
    checks = json.loads((main(["doctor", "--json"]), capsys.readouterr().out)[1])
    assert {c["name"]: c for c in checks}["omnibench"]["facts"]["install"] == "wheel"


def _namespace_vggt(root):
    """A vggt tree without __init__.py files, as upstream ships it (namespace packages)."""
    (root / "vggt" / "models").mkdir(parents=True)
    (root / "vggt" / "models" / "vggt.py").write_text("class VGGT: pass\n")
    return root


def test_vggt_namespace_package_location_is_its_folder(tmp_path, monkeypatch):
    import importlib

    from omnibench import doctor

    install = doctor.Install("checkout", tmp_path)
    clone = _namespace_vggt(tmp_path / "checkouts" / "vggt")
    found = {c.name: c for c in doctor.check_baselines(tmp_path, tmp_path / "checkouts", install)}["vggt code"]
    assert found.ok and "None" not in found.detail and str(clone / "vggt") in found.detail
    # the same tree importable as an installed package
    site = _namespace_vggt(tmp_path / "site")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("PYTHONPATH", str(site) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    importlib.invalidate_caches()
    found = {c.name: c for c in doctor.check_baselines(tmp_path, tmp_path / "none", install)}["vggt code"]
    assert found.ok and "None" not in found.detail and found.detail.count(str(site / "vggt")) == 2
    import sys

    try:
        import vggt

        assert doctor.module_location(vggt) == str(site / "vggt") and vggt.__file__ is None
    finally:
        sys.modules.pop("vggt", None)


def test_missing_timm_fix_installs_the_torchvision_of_this_torch(tmp_path, monkeypatch):
    import torch

    from omnibench import doctor

    repo = tmp_path / "OpenStereo"
    from omnibench.methods.lightstereo import LIGHTSTEREO_FILE

    (repo / LIGHTSTEREO_FILE).parent.mkdir(parents=True)
    (repo / LIGHTSTEREO_FILE).write_text("")
    monkeypatch.setenv("OMNIBENCH_OPENSTEREO_REPO", str(repo))
    versions = {"timm": None, "torchvision": "0.28.0"}   # PyPI's torchvision: no +cpu tag
    monkeypatch.setattr(doctor, "_version", versions.get)
    monkeypatch.setattr(torch, "__version__", "2.13.0+cpu")
    monkeypatch.setattr(torch.version, "cuda", None)

    def fix():
        checks = doctor.check_baselines(tmp_path, tmp_path, doctor.Install("wheel"))
        return {c.name: c for c in checks}["lightstereo code"].fix

    assert fix().startswith("pip install --no-deps timm && pip install --no-deps torchvision==0.28.0 "
                            "--index-url https://download.pytorch.org/whl/cpu ")
    versions["torchvision"] = "0.28.0+cpu"   # already the CPU build for this torch: kept
    assert fix().startswith("pip install --no-deps timm (keeps torch 2.13.0+cpu")
    monkeypatch.setattr(torch, "__version__", "2.4.1+cu121")
    monkeypatch.setattr(torch.version, "cuda", "12.1")
    versions["torchvision"] = None
    assert "torchvision==0.19.1 --index-url https://download.pytorch.org/whl/cu121" in fix()
