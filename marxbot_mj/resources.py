"""What this machine has free now, for the checks that refuse a job before it starts."""

from __future__ import annotations

import os


def free_memory() -> int:
    """Bytes of physical memory free now (glibc's count of available pages)."""
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
