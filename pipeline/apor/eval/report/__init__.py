"""Rendering score results: the tables (one renderer for `apor score` and `apor eval`), the
Markdown documents, the charts, and the eval folder's files."""
