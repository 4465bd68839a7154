"""Helpers the tests share: golden files, log comparison, digests of outputs."""
