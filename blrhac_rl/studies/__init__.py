"""Studies: Table 1, the adaptation study, compute accounting and the one-command reproduction."""
