"""Reproduction of the paper's Table I and Figs. 2-5."""
