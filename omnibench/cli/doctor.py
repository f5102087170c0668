"""``omnibench doctor``: what works on this machine and what is missing, with the exact fix for each."""

from __future__ import annotations

from omnibench.cli._style import add_output_options, print_json

ORDER = 99


def register(sub) -> None:
    p = sub.add_parser(
        "doctor", help="check this machine: Python, renderers, torch/CUDA, deploy tools, baselines",
        description="Report Python and the omnibench version/commit, the libLLVM Dr.Jit loads and the Mitsuba "
                    "variants that really trace a ray (llvm, cuda; each probed in a child process, so a variant "
                    "that aborts is reported, not fatal), pyrender's OSMesa/EGL contexts, torch and its CUDA "
                    "devices, onnxruntime, TensorRT, Ray, and for each baseline (vggt, lightstereo, omnistereo) "
                    "whether its code imports, its weights are found and its GPU need is met. Each missing thing "
                    "comes with its fix. Exit code 1 when something the default path needs (marked required) is "
                    "missing.")
    p.add_argument("--weights-dir", default="baselines/weights", metavar="DIR",
                   help="where the baselines' weights are looked for (DIR/vggt, DIR/lightstereo), relative to the "
                        "current folder as in baselines/README.md")
    p.add_argument("--checkouts-dir", default="baselines/checkouts", metavar="DIR",
                   help="where baseline clones are looked for (DIR/vggt, DIR/OpenStereo, DIR/OmniStereo) unless "
                        "OMNIBENCH_OPENSTEREO_REPO / OMNIBENCH_OMNISTEREO_REPO say otherwise")
    p.add_argument("--json", action="store_true", help="print the checks as a JSON list")
    add_output_options(p, progress=False, quiet_help="print only the checks that are not ok (each with its fix) "
                                                      "and the summary line")
    p.set_defaults(func=run)


def run(args) -> int:
    import dataclasses

    from omnibench.doctor import run_checks

    checks = run_checks(args.weights_dir, args.checkouts_dir)
    failed_required = [c for c in checks if c.required and not c.ok]
    if args.json:
        print_json([dataclasses.asdict(c) for c in checks])
        return 1 if failed_required else 0
    group = None
    for c in checks:
        if args.quiet and c.ok:
            continue
        if c.group != group:
            group = c.group
            print(f"{group}:")
        mark = "ok  " if c.ok else ("FAIL" if c.required else "--  ")
        print(f"  [{mark}] {c.name}: {c.detail}")
        if not c.ok and c.fix:
            print(f"         fix: {c.fix}")
    missing = [c for c in checks if not c.ok]
    print(f"{len(checks) - len(missing)} of {len(checks)} checks ok" +
          (f"; {len(failed_required)} required missing" if failed_required else
           "; everything the default path needs works"))
    return 1 if failed_required else 0
