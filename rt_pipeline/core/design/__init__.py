"""Observer gain design: the matrices of Eq. 3-6, the LMI of Eq. 3-23 and its polytopic (gain-scheduled) form."""
