"""Fixtures shared by several test modules."""

import pytest


@pytest.fixture(scope="session")
def task57_privileged():
    """LIBERO libero_90 task 57 without a renderer (the scripted expert's env), built once per run."""
    from tarc_vla.base.demos import PrivilegedEnv, task_info

    penv = PrivilegedEnv(task_info("libero_90", 57))
    yield penv
    penv.close()
