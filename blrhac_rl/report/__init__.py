"""Reports: tables (CSV + markdown), figures (PNG) and the reproduction report."""

from .tables import markdown_table, read_csv, write_csv, write_text

__all__ = ["markdown_table", "read_csv", "write_csv", "write_text"]
