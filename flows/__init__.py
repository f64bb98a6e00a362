"""Prefect flows: short, and read like the pipeline diagram. ``convert`` turns episode
folders into robot demonstrations (see flows/convert.py for the DAG and what is wired)."""

from .convert import CHAIN, ConvertParams, convert

__all__ = ["CHAIN", "ConvertParams", "convert"]
