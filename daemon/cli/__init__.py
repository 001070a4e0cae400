"""`pickctl`: the command line (`main`), the verbs that talk to a running pickd (`daemon_verbs`,
over `client`), and the record tools (`logtools`)."""
