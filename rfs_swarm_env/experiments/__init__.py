"""Experiments: the paper's runs on the library's components."""
