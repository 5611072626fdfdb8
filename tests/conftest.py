"""Shared pytest setup: render headless (pygame's dummy video driver), and keep the plan cache
(on disk by default, docs/model.md §Plan cache) in a temporary directory: the suite never writes
into the user's cache.  Set at import, so subprocesses the tests start inherit it too."""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
_CACHE_HOME = tempfile.mkdtemp(prefix="formation_env-tests-")
os.environ["XDG_CACHE_HOME"] = _CACHE_HOME  # the default directory, where a test unsets the variable
os.environ["FORMATION_ENV_PLAN_CACHE"] = os.path.join(_CACHE_HOME, "plans")
atexit.register(shutil.rmtree, _CACHE_HOME, ignore_errors=True)
