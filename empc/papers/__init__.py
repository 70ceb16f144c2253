"""Reproductions of the source papers, apart from the compiler (which never imports them):
the cart-pole study of seed 002 (:mod:`empc.papers.cartpole_study`) and the robust LMI MPC of seed 001
(:mod:`empc.papers.robust_lmi`)."""
