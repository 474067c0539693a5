"""The three PSoC programs of Appendix A.2, one module per C listing: PSoC_GRP (A.2.1),
PSoC_APF (A.2.2), PSoC_MOTOR (A.2.3)."""
