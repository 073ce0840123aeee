"""Strip what the GPU runs never load from the wheels in ``.whl`` so the tree plus ``.whl`` fits
the 64 MiB a device call may carry.

    python benchmarks/slim_wheels.py .whl

Drops the data files (not the ``.py`` modules) of mujoco_playground's locomotion and manipulation
tasks (Menagerie-based; the DMC tasks of ``envs/`` need neither), MJX's ``test_data`` and the
``glfw`` wheel (only MuJoCo's interactive viewer imports it), and rewrites each wheel's RECORD
without the dropped files. Idempotent: a wheel with nothing left to drop is not rewritten.
"""

import argparse
import glob
import os
import zipfile

DROP = {
    "playground-": lambda f: (f.startswith(("mujoco_playground/_src/locomotion/",
                                            "mujoco_playground/_src/manipulation/"))
                              and not f.endswith(".py")),
    "mujoco_mjx-": lambda f: f.startswith("mujoco/mjx/test_data/"),
}


def slim(path: str, drop) -> int:
    with zipfile.ZipFile(path) as src:
        dropped = {i.filename for i in src.infolist() if drop(i.filename)}
        if not dropped:
            return 0
        tmp = path + ".tmp"
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as out:
            for info in src.infolist():
                if info.filename in dropped:
                    continue
                data = src.read(info.filename)
                if info.filename.endswith(".dist-info/RECORD"):
                    kept = [line for line in data.decode().splitlines()
                            if line.split(",")[0] not in dropped]
                    data = ("\n".join(kept) + "\n").encode()
                out.writestr(info, data)
    os.replace(tmp, path)
    return len(dropped)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("wheels", help="the folder of wheels (.whl)")
    a = p.parse_args()
    for path in sorted(glob.glob(os.path.join(a.wheels, "*.whl"))):
        name = os.path.basename(path)
        if name.startswith("glfw-"):
            os.remove(path)
            print(f"{name}: removed")
            continue
        for prefix, drop in DROP.items():
            if name.startswith(prefix):
                print(f"{name}: {slim(path, drop)} files dropped, {os.path.getsize(path) >> 10} KiB")
    total = sum(os.path.getsize(f) for f in glob.glob(os.path.join(a.wheels, "*.whl")))
    print(f"{a.wheels}: {total / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
