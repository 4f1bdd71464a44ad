"""The report: every table and figure of the dissertation next to its published value."""
