"""The paper's rules as pure functions; every consumer imports them from here."""
