"""
The JSON record of a result: one function for ``qeelgs`` offline and ``qeelgs query``.

Both commands print the same keys with the same values, so the two can be
diffed: sampled-data keys without a value (no sample time configured) and an
empty ``reason`` are left out.
"""

__all__ = ['REASON_KEYS', 'SAMPLED_KEYS', 'tidy_record']

#: Record keys left out when their value is None (no sample time).
SAMPLED_KEYS = ('sample_time', 'steps', 'e_min_zoh', 'e_min_discrete', 'r2_zoh', 'r2_discrete',
                'rel_error_estimate_zoh', 'rel_error_estimate_discrete')
#: Explanations left out when empty (nothing to explain).
REASON_KEYS = ('reason', 'sampled_reason')


def tidy_record(record):
    """Drop the sampled-data keys whose value is None and empty reasons; return it."""
    for key in SAMPLED_KEYS:
        if key in record and record[key] is None:
            del record[key]
    for key in REASON_KEYS:
        if key in record and not record[key]:
            del record[key]
    return record
