"""What every mav_explore node shares (spinning, signals, parameter declaration, start-up errors) and the naming
rules of topics; no package imports another only to get these."""
