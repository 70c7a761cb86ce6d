"""Scoring a policy: open-loop replay of the recorded episodes, closed-loop trial judging, Table I."""
