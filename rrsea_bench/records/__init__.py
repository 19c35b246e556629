"""What a lab keeps of its runs: the catalogue (SQLite or PostgreSQL) and JUnit XML."""
