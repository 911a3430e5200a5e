"""State-space construction methods: method 1 (ellipsoids), method 2 (local models), the hand-designed grid."""
