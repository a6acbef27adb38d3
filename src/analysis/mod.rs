//! Run analysis: summary, report and figures computed from recorded data.
