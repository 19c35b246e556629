"""A password is redacted whole, and every piece of it a driver may quote, longest first."""

from __future__ import annotations

from rrsea_bench.errors import redact, remember_secrets


def test_a_password_whose_piece_ends_another_piece_is_hidden_whole() -> None:
    """The password "zzzz@azzzz" has the pieces "zzzz" and "azzzz" (a driver quotes the part
    after an "@" as a host): replaced longest first, "azzzz" goes whole; shortest-looking first
    ("zzzz" sorts after "azzzz") it would leave "a***", a letter of the password in a log.
    Mutant survivor: `sorted(_SECRETS, reverse=True)` without `key=len`."""
    remember_secrets("rrsea-bench runs list --catalog postgresql://lab:zzzz@azzzz@db.example/runs")
    said = redact("could not translate host name 'azzzz@db.example': also zzzz")
    assert "zzzz" not in said and "azzz" not in said and "a***" not in said, said
    assert said == "could not translate host name '***@db.example': also ***"
