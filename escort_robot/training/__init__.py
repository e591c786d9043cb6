"""Training the perception heads: data, losses' loops, metrics and reports (``train``)."""
