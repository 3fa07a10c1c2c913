"""Side-by-side studies: Fig. 3 timing, peers (baseline, the weighted two-level peer), balance
envelope, sweeps.

Modules:
    fig3: per-cycle solve time of the Table I stepping motion, reduced vs full formulation
        timed on the same state sequence (Fig. 3 of Herzog et al. 2014).
    envelope: the linear-inverted-pendulum capture-point bound and the bisection of the
        largest survived push impulse per direction.
    sweep: episodes (one push run each), local process-pool and Ray back-ends, the resumable
        Parquet result store.
    tsid_peer: the "weighted" peer, TSID's biped set-up as two weighted levels of hidyn tasks.
    report: one Markdown page with the tables and plots of a sweep directory.
    cli: ``hidyn sweep`` and ``hidyn report``.
"""
