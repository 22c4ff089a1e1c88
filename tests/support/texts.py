"""Small model texts several test modules write to files."""

FOREST = """\
mdp forest
param S = 3
param p = 0.1
discount 0.96
state age : 0..S - 1 init 0
action wait : p : age' = 0 | 1 - p : age' = min(age + 1, S - 1)
action cut  : age' = 0
reward wait_old : 4 when age == S - 1 on wait
reward cut_wood : (if age == S - 1 then 2.0 else if age == 0 then 0.0 else 1.0) on cut
"""
