"""A pytest plugin for the bare-clone check (tests/engine/test_bare_clone.py): keep only the tests
that need what lies beside the checkout in ../shared, i.e. every test that requests the
``checkpoint`` fixture (directly or through another fixture)."""


def pytest_collection_modifyitems(config, items):
    keep = [i for i in items if "checkpoint" in getattr(i, "fixturenames", ())]
    config.hook.pytest_deselected(items=[i for i in items if i not in keep])
    items[:] = keep
