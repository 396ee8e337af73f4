"""Operations tools: the site router, certificates, access control, doctor, metrics, supervision."""
