"""The TMote Sky's programs (Appendix A.1): the COAC (A.1.1, and the twin's escape beside it), the
Motor stub (A.1.2) and the main process (A.1.3), on CRTK (tmote/crtk), the component runtime
of Fig. 3.5. Contiki's process model (protothreads as generators) is rain_twin.sim.contiki."""
