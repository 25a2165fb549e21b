"""Benchmarks and research studies: they are not the product, and nothing below imports them."""
