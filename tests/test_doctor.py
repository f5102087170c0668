"""``omnibench doctor`` names what works and what is missing, each missing thing with a fix, and a
probe that aborts its process (as Dr.Jit does with a bad libLLVM) is a finding, not a crash."""

import json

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
