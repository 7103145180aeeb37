"""Speech + motion corpora: the GENEA 2020 layout (canonical) and builders that produce it."""
