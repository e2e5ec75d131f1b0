"""sims.studies' reports: the gain-map tables that docs/STUDIES.md quotes."""

from sims.studies import GAINS, markdown


def test_gain_maps_write_one_table_per_metric_with_k_p_rows_k_d_columns_and_tags() -> None:
    summary = {vib: {"K_D": [0.5, 2.0], "K_P": [1.0],
                     "base_settling_time_s": [[1.25, None]], "peak_active_force_contact_N": [[0.5, 3.0]],
                     "tags": {"base_settling_time_s": [[None, "not settled"]],
                              "peak_active_force_contact_N": [[None, None]]}}
               for vib in GAINS}
    text = markdown("gain-maps", summary)
    kd, kp = GAINS["avee"][0], GAINS["avee"][1]
    assert (f"\nAVEE base settling time [s] (rows {kp}, columns {kd}):\n\n"
            f"| {kp} \\ {kd} | 0.5 | 2 |\n|---|---|---|\n| 1 | 1.25 | not settled |\n") in text
    assert (f"\nAVEE peak active force in contact [N]:\n\n"
            f"| {kp} \\ {kd} | 0.5 | 2 |\n|---|---|---|\n| 1 | 0.5 | 3 |") in text
    assert text.count("|---|---|---|") == 2 * len(GAINS)
