"""Make the official nuscenes-devkit importable without its plotting and dataset dependencies.

The evaluation code we compare against imports cv2, matplotlib, shapely, PIL and the like at module
level but never calls them on the paths we run. `install()` puts empty stand-in modules for them on
the import path (any attribute is another stand-in, any call returns one) and replaces tqdm by the
identity, so the devkit runs with only numpy (and pyquaternion where a caller needs it) installed.
Used by scripts/checks/devkit_seg.py and the fixture generators under crates/ghostpoint-eval.
"""
import importlib.abc
import importlib.machinery
import sys
import types

STUBBED = ("cv2", "matplotlib", "sklearn", "shapely", "descartes", "PIL", "cachetools", "fire", "pycocotools", "scipy", "pandas")


class _Stub(types.ModuleType):
    def __getattr__(self, k):
        if k.startswith("__"):
            raise AttributeError(k)
        return _Stub(self.__name__ + "." + k)

    def __call__(self, *a, **kw):
        return _Stub("call")


class _Finder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def __init__(self, names):
        self.names = names

    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in self.names:
            return importlib.machinery.ModuleSpec(name, self, is_package=True)
        return None

    def create_module(self, spec):
        m = _Stub(spec.name)
        m.__path__ = []
        return m

    def exec_module(self, module):
        pass


def install(extra=()):
    """Stub STUBBED and `extra` (e.g. "pyquaternion"); tqdm becomes the identity."""
    sys.meta_path.insert(0, _Finder(STUBBED + tuple(extra)))
    tqdm = types.ModuleType("tqdm")
    tqdm.tqdm = lambda it=None, **kw: it
    sys.modules["tqdm"] = tqdm
