//! `bestshot-coordinator`: splits the still-unseen target among the fleet,
//! tracks agents through liveliness and answers dashboard queries. It holds
//! no state the agents cannot give back. Built by the fleet issue; nothing
//! here yet.
