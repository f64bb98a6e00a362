"""Prefect flows (thin wrappers around engine stages). They arrive with the orchestration issue; the pure library is engine/."""
