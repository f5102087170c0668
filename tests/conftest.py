import os

# Dr.Jit kernel cache in a writable place (CI runs on a clean clone).
os.environ.setdefault("DRJIT_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".drjit-cache"))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
