"""Madgwick 6/9-axis attitude filter and wingbeat-harmonic RLS slow-pitch estimator."""
