"""The paper's rules as pure functions; every consumer imports them from here."""

RULE_VERSION = "endocausal-rules-2.0.0"  # bump when any rule's output changes
