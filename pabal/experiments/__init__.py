"""The paper's experiments: trained policy files, `pabal eval` (Table 3), training curves
(Fig. 2) and demonstrations (Figs. 6 to 9), plus the rule-based gap-acceptance baseline."""
