"""The paper's experiments in simulation: Table I, the claims check, sweeps, reports, plots."""
