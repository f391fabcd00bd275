"""What GCBC and GCIQL share, after OGBench's ``impls/utils``: the config base, goal relabelling, networks
and acting with the Gaussian actor."""
