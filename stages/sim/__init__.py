"""Simulator pieces shared by both testbeds (the generated WAM)."""
