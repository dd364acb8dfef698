-- A policy row's contributions (some 240 KB for 10,000 keys) were
-- compressed with pglz on every insert: about a tenth of the server's CPU
-- time in a one-client submit. lz4 compresses them about as well in a
-- fraction of the time. A server built without lz4 stores them
-- uncompressed instead (still out of line, without pglz). Applies to the
-- values written from now on. (0003 is the evidence fillfactor.)
DO $$
BEGIN
    ALTER TABLE policies ALTER COLUMN contributions SET COMPRESSION lz4;
EXCEPTION WHEN feature_not_supported OR invalid_parameter_value THEN
    ALTER TABLE policies ALTER COLUMN contributions SET STORAGE EXTERNAL;
END
$$;
