"""Shared pytest setup: render headless (pygame's dummy video driver)."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
