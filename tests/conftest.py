"""Shared by every test folder.  Pytest puts this folder on sys.path (prepend import mode, this
conftest has no package), so `import paper_reference` works from any test file."""
